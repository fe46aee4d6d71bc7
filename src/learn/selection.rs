//! Model selection per user (`docs/learning.md`, "Model selection").
//!
//! Every candidate (a learner at one of its regularisation strengths) is scored on the
//! user's implied actions, by K-fold cross-validation (`cv`, the default) or on the paper's
//! hash split (`split`). Among the candidates within one standard error of the best, the one
//! with the fewest parameters wins, then the most regularised (Breiman's one-standard-error
//! rule): a richer model must earn its place. Under `cv` the winner is refit on all the data;
//! under `split` it is the model trained on the split's training side, as in the paper.
//! Folds come from a stable hash of event ids, like the split, so an event keeps its fold as
//! data grows.

use serde::{Deserialize, Serialize};

use super::Feedback;
use super::hyperparams::ValidHyperparams;
use super::learner::{Fitted, Learner, LearnerName};
use super::split::{position, split_feedback};
use super::trainer::TrainError;

/// How candidates are scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SelectionMethod {
    /// K-fold cross-validation, folds by the hash of event ids.
    Cv,
    /// The paper's single hash split (every model trained before there was a choice).
    #[default]
    Split,
}

impl std::str::FromStr for SelectionMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cv" => Ok(Self::Cv),
            "split" => Ok(Self::Split),
            _ => Err(format!(
                "unknown model selection {s:?} (expected cv or split)"
            )),
        }
    }
}

/// Selection settings, checked at start.
#[derive(Debug, Clone, PartialEq)]
pub struct SelectionSettings {
    /// The candidate learners, at least one.
    pub learners: Vec<LearnerName>,
    /// How candidates are scored.
    pub method: SelectionMethod,
    /// Folds under `cv`, at least 2.
    pub folds: u32,
    /// Share held out by the hash split: the validation side under `split`, and the stop-rule
    /// set of a learner that holds out (the paper's) under `cv`.
    pub validation_fraction: f64,
    /// The paper trainer's settings.
    pub hyperparams: ValidHyperparams,
}

impl SelectionSettings {
    /// The paper's method: its learner alone, on its hash split.
    pub fn paper(hyperparams: ValidHyperparams, validation_fraction: f64) -> Self {
        Self {
            learners: vec![LearnerName::Paper],
            method: SelectionMethod::Split,
            folds: 5,
            validation_fraction,
            hyperparams,
        }
    }
}

/// One candidate's score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CandidateScore {
    /// The learner.
    pub learner: LearnerName,
    /// Its regularisation strength; null for the paper's learner.
    pub strength: Option<f64>,
    /// Accuracy on held-out implied actions (cross-validated under `cv`, on the split's
    /// validation side under `split`); null when the candidate could not be trained.
    pub cv_accuracy: Option<f64>,
    /// Standard error of that accuracy.
    pub standard_error: Option<f64>,
    /// Folds it was scored on (1 under `split`); fewer than the folds when it was stopped
    /// early because it could no longer be chosen.
    #[serde(default)]
    pub folds: u32,
}

/// The fold of an event, 0..k, from the hash of its id. The hash is domain-separated from
/// the split's, so the paper trainer's stop-rule split inside a fold is not the fold itself.
pub fn fold_of(id: &str, folds: u32) -> usize {
    let k = folds.max(1) as usize;
    let mut identity = Vec::with_capacity(FOLD_DOMAIN.len() + id.len());
    identity.extend_from_slice(FOLD_DOMAIN);
    identity.extend_from_slice(id.as_bytes());
    ((position(&identity) * k as f64) as usize).min(k - 1)
}

/// Prefixed to an event id before hashing it for its fold.
const FOLD_DOMAIN: &[u8] = b"tactician cv fold\0";

struct Scored {
    score: CandidateScore,
    parameters: usize,
    /// Scored on every fold (a costly candidate stops early once it cannot be chosen).
    complete: bool,
    /// The model to publish if it wins: trained on the split's training side under `split`,
    /// on all the data under `cv` (when the fit was needed for the folds anyway).
    fitted: Option<Fitted>,
}

impl Scored {
    fn accuracy(&self) -> Option<f64> {
        self.score.cv_accuracy
    }
}

/// Selects, fits and scores the user's model from identified feedback.
pub fn select(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    seed: u64,
) -> Result<Fitted, TrainError> {
    let learners: Vec<&'static dyn Learner> =
        settings.learners.iter().map(|l| l.learner()).collect();
    let (mut scored, refit) = match settings.method {
        SelectionMethod::Split => (score_on_split(events, settings, &learners, seed)?, false),
        SelectionMethod::Cv => (score_by_folds(events, settings, &learners, seed)?, true),
    };
    let winner = one_standard_error(&scored).ok_or(TrainError::NoCandidate)?;
    let learner = scored[winner].score.learner.learner();
    let strength = scored[winner].score.strength;
    let accuracy = scored[winner].accuracy().unwrap_or(0.0);
    let mut fitted = match scored[winner].fitted.take() {
        Some(fitted) => fitted,
        None if refit => fit_on(learner, events, strength, settings, seed)?,
        None => return Err(TrainError::NoCandidate),
    };
    fitted.report.validation_accuracy = accuracy;
    fitted.report.learner = learner.name();
    fitted.report.selection = settings.method;
    fitted.report.candidates = scored.iter().map(|s| s.score).collect();
    Ok(fitted)
}

/// Fits a learner on all of `events`; one that holds out trains on the hash split's training
/// side and stops by its validation side, as it always has.
fn fit_on(
    learner: &dyn Learner,
    events: &[(String, Feedback)],
    strength: Option<f64>,
    settings: &SelectionSettings,
    seed: u64,
) -> Result<Fitted, TrainError> {
    if learner.holds_out() {
        let (training, held_out) = split_feedback(events, settings.validation_fraction);
        learner.fit(&training, &held_out, strength, &settings.hyperparams, seed)
    } else {
        let training: Vec<Feedback> = events.iter().map(|(_, f)| *f).collect();
        learner.fit(&training, &[], strength, &settings.hyperparams, seed)
    }
}

fn correct(fitted: &Fitted, feedback: &[Feedback]) -> usize {
    feedback
        .iter()
        .filter(|f| fitted.model.decide(&f.context) == f.implied_action())
        .count()
}

fn score_on_split(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    learners: &[&'static dyn Learner],
    seed: u64,
) -> Result<Vec<Scored>, TrainError> {
    let (training, validation) = split_feedback(events, settings.validation_fraction);
    if training.is_empty() {
        return Err(TrainError::EmptyTrainingSet);
    }
    if validation.is_empty() {
        return Err(TrainError::EmptyValidationSet);
    }
    let n = validation.len() as f64;
    let mut scored = Vec::new();
    for learner in learners {
        let path = learner.fit_path(&training, &validation, &settings.hyperparams, seed);
        for (strength, fitted) in learner.strengths().iter().zip(path) {
            let fitted = fitted.ok();
            let accuracy = fitted.as_ref().map(|f| correct(f, &validation) as f64 / n);
            scored.push(Scored {
                score: CandidateScore {
                    learner: learner.name(),
                    strength: *strength,
                    cv_accuracy: accuracy,
                    standard_error: accuracy.map(|a| (a * (1.0 - a) / n).sqrt()),
                    folds: 1,
                },
                parameters: learner.parameters(),
                complete: true,
                fitted,
            });
        }
    }
    Ok(scored)
}

/// SplitMix64 of the seed and fold: an independent seed for every fold's fit.
fn fold_seed(seed: u64, fold: usize) -> u64 {
    let mut z = seed.wrapping_add((fold as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One fold: its held-out events and the events it trains on, all of them and (for a
/// learner that holds out) split again by the hash split.
struct Fold {
    held_out: Vec<Feedback>,
    training: Vec<Feedback>,
    inner: (Vec<Feedback>, Vec<Feedback>),
}

/// One candidate's held-out counts, fold by fold.
#[derive(Default)]
struct Tally {
    correct: usize,
    total: usize,
    fold_accuracies: Vec<f64>,
    failed: bool,
}

fn score_by_folds(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    learners: &[&'static dyn Learner],
    seed: u64,
) -> Result<Vec<Scored>, TrainError> {
    let k = settings.folds.max(2) as usize;
    let assigned: Vec<usize> = events
        .iter()
        .map(|(id, _)| fold_of(id, settings.folds))
        .collect();
    let folds: Vec<Fold> = (0..k)
        .map(|fold| {
            let (mut held_out, mut identified) = (Vec::new(), Vec::new());
            for (event, &a) in events.iter().zip(&assigned) {
                if a == fold {
                    held_out.push(event.1);
                } else {
                    identified.push(event.clone());
                }
            }
            Fold {
                held_out,
                training: identified.iter().map(|(_, f)| *f).collect(),
                inner: split_feedback(&identified, settings.validation_fraction),
            }
        })
        .filter(|f| !f.held_out.is_empty() && !f.training.is_empty())
        .collect();
    if folds.is_empty() {
        return Err(if events.is_empty() {
            TrainError::EmptyTrainingSet
        } else {
            TrainError::EmptyValidationSet
        });
    }
    let total: usize = folds.iter().map(|f| f.held_out.len()).sum();
    let all: Vec<Feedback> = events.iter().map(|(_, f)| *f).collect();
    // The cheap learners first: their scores let a costly one stop as soon as it cannot
    // reach them.
    let mut order: Vec<&'static dyn Learner> = learners.to_vec();
    order.sort_by_key(|l| l.holds_out());
    let mut scored = Vec::new();
    for learner in order {
        // A learner fitted on all the data as well starts each fold from that fit, which is
        // the refit if it wins.
        let whole = (!learner.holds_out())
            .then(|| learner.fit_path(&all, &[], &settings.hyperparams, seed));
        let floor = eligibility_floor(&scored);
        let mut tallies: Vec<Tally> = learner
            .strengths()
            .iter()
            .map(|_| Tally::default())
            .collect();
        for (index, fold) in folds.iter().enumerate() {
            let fold_seed = fold_seed(seed, index);
            let path = match &whole {
                Some(near) => learner.fit_path_near(
                    &fold.training,
                    &[],
                    &settings.hyperparams,
                    fold_seed,
                    near,
                ),
                // A learner that holds out trains as it does on all the data: on the hash
                // split of the fold's training events, never stopping by the held-out fold.
                None => learner.fit_path(
                    &fold.inner.0,
                    &fold.inner.1,
                    &settings.hyperparams,
                    fold_seed,
                ),
            };
            for (tally, fitted) in tallies.iter_mut().zip(path) {
                match fitted {
                    Ok(fitted) => {
                        let c = correct(&fitted, &fold.held_out);
                        tally.correct += c;
                        tally.total += fold.held_out.len();
                        tally
                            .fold_accuracies
                            .push(c as f64 / fold.held_out.len() as f64);
                    }
                    Err(_) => tally.failed = true,
                }
            }
            // Stop once no strength can reach the floor even with every remaining answer right.
            let hopeless = |t: &Tally| {
                t.failed
                    || floor
                        .is_some_and(|f| ((t.correct + total - t.total) as f64) < f * total as f64)
            };
            if tallies.iter().all(hopeless) {
                break;
            }
        }
        let mut whole = whole.map(Vec::into_iter);
        for (strength, tally) in learner.strengths().iter().zip(tallies) {
            let accuracy = (!tally.failed && tally.total > 0)
                .then(|| tally.correct as f64 / tally.total as f64);
            scored.push(Scored {
                score: CandidateScore {
                    learner: learner.name(),
                    strength: *strength,
                    cv_accuracy: accuracy,
                    standard_error: accuracy.map(|_| standard_error(&tally.fold_accuracies)),
                    folds: tally.fold_accuracies.len() as u32,
                },
                parameters: learner.parameters(),
                complete: tally.total == total,
                fitted: whole.as_mut().and_then(|w| w.next()).and_then(Result::ok),
            });
        }
    }
    Ok(scored)
}

/// The accuracy a candidate needs to be eligible under the one-standard-error rule, given
/// the candidates scored so far.
fn eligibility_floor(scored: &[Scored]) -> Option<f64> {
    scored
        .iter()
        .filter(|s| s.complete)
        .filter_map(|s| Some((s.accuracy()?, s.score.standard_error.unwrap_or(0.0))))
        .fold(None, |best: Option<(f64, f64)>, (a, se)| match best {
            Some((b, _)) if b >= a => best,
            _ => Some((a, se)),
        })
        .map(|(a, se)| a - se)
}

/// Standard error of the mean of the fold accuracies.
fn standard_error(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    if values.len() < 2 {
        return 0.0;
    }
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (variance / n).sqrt()
}

/// The index of the winner: among candidates within one standard error of the best, the
/// fewest parameters, then the strongest regularisation, then the earliest listed.
fn one_standard_error(scored: &[Scored]) -> Option<usize> {
    let (best, best_accuracy) = scored
        .iter()
        .enumerate()
        .filter(|(_, s)| s.complete)
        .filter_map(|(i, s)| Some((i, s.accuracy()?)))
        .fold(None, |best: Option<(usize, f64)>, (i, a)| match best {
            Some((_, b)) if b >= a => best,
            _ => Some((i, a)),
        })?;
    let floor = best_accuracy - scored[best].score.standard_error.unwrap_or(0.0);
    scored
        .iter()
        .enumerate()
        .filter(|(_, s)| s.complete && s.accuracy().is_some_and(|a| a >= floor))
        .min_by(|(i, a), (j, b)| {
            a.parameters
                .cmp(&b.parameters)
                .then_with(|| {
                    let strength = |s: &Scored| s.score.strength.unwrap_or(0.0);
                    strength(b).total_cmp(&strength(a))
                })
                .then(i.cmp(j))
        })
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests;

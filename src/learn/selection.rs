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

mod prior;
mod scoring;

use serde::{Deserialize, Serialize};

use std::sync::Arc;

use super::Feedback;
use super::ensemble::{Ensemble, bootstrap};
use super::hyperparams::ValidHyperparams;
use super::learner::{Fitted, Learner, LearnerName};
use super::model::Model;
use super::off_policy::{self, Estimate, OffPolicyReport};
use super::split::{position, split_feedback};
use super::trainer::TrainError;
pub use prior::{PRIOR_EVENTS, Prior, PriorCandidate, PriorRecord};
use scoring::{score_by_folds, score_on_split};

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
    /// Blend the population model into personal models as a prior.
    pub population_prior: bool,
    /// Bootstrap members trained beside the winner for Thompson sampling (0: none).
    pub ensemble_members: u32,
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
            population_prior: false,
            ensemble_members: 0,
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
    /// Its off-policy estimate on the held-out events with known propensities, each scored
    /// by the fit that did not see it; null without such events.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub off_policy: Option<Estimate>,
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
    /// Its answers on the held-out events, for the prior's choice.
    held_out: Vec<HeldOut>,
}

/// A candidate's answer on a held-out event, by a fit that did not see it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct HeldOut {
    /// The event's index in the user's events.
    event: usize,
    /// Whether the fit decided its implied action.
    correct: bool,
    /// The fit's preference for `lane_change` there.
    preference: f64,
    /// Events the fit was trained on.
    trained_on: usize,
}

impl Scored {
    fn accuracy(&self) -> Option<f64> {
        self.score.cv_accuracy
    }
}

/// Selects, fits and scores the user's model from identified feedback; with a `prior` (and
/// `population_prior` set) the winner is blended with it as far as held-out answers say.
pub fn select(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    seed: u64,
    prior: Option<&Prior>,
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
    let mut accuracy = scored[winner].accuracy().unwrap_or(0.0);
    let mut fitted = match scored[winner].fitted.take() {
        Some(fitted) => fitted,
        None if refit => fit_on(learner, events, strength, settings, seed, false)?,
        None => return Err(TrainError::NoCandidate),
    };
    if let Some(prior) = prior.filter(|_| settings.population_prior)
        && let Some((record, blended)) = prior::choose(&scored[winner].held_out, events, prior)
    {
        fitted.model = prior::apply(fitted.model, &record, prior);
        accuracy = blended;
        fitted.report.prior = Some(record);
    }
    if settings.ensemble_members > 0 {
        fitted.model = with_members(fitted.model, learner, events, strength, settings, seed);
    }
    for s in &mut scored {
        s.score.off_policy = cross_fitted(&s.held_out, events);
    }
    fitted.report.validation_accuracy = accuracy;
    fitted.report.learner = learner.name();
    fitted.report.selection = settings.method;
    fitted.report.candidates = scored.iter().map(|s| s.score).collect();
    fitted.report.off_policy = Some(OffPolicyReport {
        chosen: scored[winner].score.off_policy,
        uniform: off_policy::of_uniform(events.iter().map(|(_, f)| f)),
        active: None,
    });
    Ok(fitted)
}

/// A candidate's off-policy estimate from its held-out answers: the arm its fold's fit chose
/// on each event is the implied action if it was right, the other one if not.
fn cross_fitted(answers: &[HeldOut], events: &[(String, Feedback)]) -> Option<Estimate> {
    off_policy::of_arms(answers.iter().filter_map(|h| {
        let f = &events.get(h.event)?.1;
        let implied = f.implied_action();
        Some((f, if h.correct { implied } else { implied.other() }))
    }))
}

/// The published model with its Thompson-sampling members: the winner's learner at its
/// strength, refit on seeded bootstrap resamples of the events. A member whose fit fails is
/// left out; with fewer than two the model goes out alone, and `explore: true` falls back
/// to ε-greedy for it.
fn with_members(
    model: Model,
    learner: &dyn Learner,
    events: &[(String, Feedback)],
    strength: Option<f64>,
    settings: &SelectionSettings,
    seed: u64,
) -> Model {
    let members: Vec<Model> = (0..settings.ensemble_members)
        .filter_map(|i| {
            let seed = member_seed(seed, i);
            let resample: Vec<(String, Feedback)> = bootstrap(events.len(), seed)
                .into_iter()
                .map(|j| events[j].clone())
                .collect();
            fit_on(learner, &resample, strength, settings, seed, true)
                .ok()
                .map(|f| f.model)
        })
        .collect();
    if members.len() < 2 {
        return model;
    }
    match Ensemble::new(model.clone(), &members) {
        Ok(ensemble) => Model::Ensemble(Arc::new(ensemble)),
        Err(_) => model,
    }
}

/// The seed of the `i`th member's resample and fit: distinct from the winner's and from
/// each other's.
fn member_seed(seed: u64, i: u32) -> u64 {
    use super::seeds::{GOLDEN, scramble};
    // The fold seeds are the seed plus multiples of GOLDEN; the xor keeps these apart.
    scramble((seed ^ 0x7468_6f6d_7073_6f6e).wrapping_add((u64::from(i) + 1).wrapping_mul(GOLDEN)))
}

/// Fits a learner on all of `events` ([`Learner::fit_unreported`] when `unreported`, for a
/// model never published itself); one that holds out trains on the hash split's training side
/// and stops by its validation side, as it always has.
fn fit_on(
    learner: &dyn Learner,
    events: &[(String, Feedback)],
    strength: Option<f64>,
    settings: &SelectionSettings,
    seed: u64,
    unreported: bool,
) -> Result<Fitted, TrainError> {
    let fit = |training: &[Feedback], held_out: &[Feedback]| {
        let hp = &settings.hyperparams;
        if unreported {
            learner.fit_unreported(training, held_out, strength, hp, seed)
        } else {
            learner.fit(training, held_out, strength, hp, seed)
        }
    };
    if learner.holds_out() {
        let (training, held_out) = split_feedback(events, settings.validation_fraction);
        fit(&training, &held_out)
    } else {
        let training: Vec<Feedback> = events.iter().map(|(_, f)| *f).collect();
        fit(&training, &[])
    }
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

//! Scoring candidates on held-out events: the hash split, or K folds.

use super::{CandidateScore, HeldOut, Scored, SelectionSettings, fold_of, standard_error};
use crate::learn::Feedback;
use crate::learn::learner::{Fitted, Learner};
use crate::learn::split::is_validation;
use crate::learn::trainer::TrainError;

/// The held-out events of one fold (or of the split) as the candidate fitted without them
/// answers them.
fn predict(fitted: &Fitted, held_out: &[(usize, Feedback)], trained_on: usize) -> Vec<HeldOut> {
    held_out
        .iter()
        .map(|(event, f)| {
            let x = f.context.normalised();
            HeldOut {
                event: *event,
                correct: fitted.model.decide_normalised(&x) == f.implied_action(),
                preference: fitted.model.preference_normalised(&x),
                trained_on,
            }
        })
        .collect()
}

pub(super) fn score_on_split(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    learners: &[&'static dyn Learner],
    seed: u64,
) -> Result<Vec<Scored>, TrainError> {
    // One pass of the split's hash: the held-out events with their index, and the rest.
    let sides = validation_sides(events, settings.validation_fraction);
    let (mut held, mut training) = (Vec::new(), Vec::new());
    for (index, ((_, f), &validation)) in events.iter().zip(&sides).enumerate() {
        if validation {
            held.push((index, *f));
        } else {
            training.push(*f);
        }
    }
    if training.is_empty() {
        return Err(TrainError::EmptyTrainingSet);
    }
    if held.is_empty() {
        return Err(TrainError::EmptyValidationSet);
    }
    let validation: Vec<Feedback> = held.iter().map(|(_, f)| *f).collect();
    let n = validation.len() as f64;
    let mut scored = Vec::new();
    for learner in learners {
        let path = learner.fit_path(&training, &validation, &settings.hyperparams, seed);
        for (strength, fitted) in learner.strengths().iter().zip(path) {
            let fitted = fitted.ok();
            let held_out = fitted
                .as_ref()
                .map(|f| predict(f, &held, training.len()))
                .unwrap_or_default();
            let accuracy = fitted
                .as_ref()
                .map(|_| held_out.iter().filter(|h| h.correct).count() as f64 / n);
            scored.push(Scored {
                score: CandidateScore {
                    learner: learner.name(),
                    strength: *strength,
                    cv_accuracy: accuracy,
                    standard_error: accuracy.map(|a| (a * (1.0 - a) / n).sqrt()),
                    folds: 1,
                    off_policy: None,
                },
                parameters: learner.parameters(),
                complete: true,
                fitted,
                held_out,
            });
        }
    }
    Ok(scored)
}

/// Whether each event is on the hash split's validation side, as
/// [`crate::learn::split::split_feedback`] decides it.
fn validation_sides(events: &[(String, Feedback)], fraction: f64) -> Vec<bool> {
    events
        .iter()
        .map(|(id, _)| is_validation(id.as_bytes(), fraction))
        .collect()
}

/// SplitMix64 of the seed and fold: an independent seed for every fold's fit.
fn fold_seed(seed: u64, fold: usize) -> u64 {
    use crate::learn::seeds::{GOLDEN, scramble};
    scramble(seed.wrapping_add((fold as u64 + 1).wrapping_mul(GOLDEN)))
}

/// One fold: its held-out events (with their index in the user's events), the events it
/// trains on, and those split again by the hash split for a learner that holds out.
struct Fold {
    held_out: Vec<(usize, Feedback)>,
    training: Vec<Feedback>,
    inner: (Vec<Feedback>, Vec<Feedback>),
}

/// One candidate's held-out answers, fold by fold.
#[derive(Default)]
struct Tally {
    held_out: Vec<HeldOut>,
    fold_accuracies: Vec<f64>,
    failed: bool,
}

impl Tally {
    fn correct(&self) -> usize {
        self.held_out.iter().filter(|h| h.correct).count()
    }
}

pub(super) fn score_by_folds(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    learners: &[&'static dyn Learner],
    seed: u64,
) -> Result<Vec<Scored>, TrainError> {
    let k = settings.folds.max(2) as usize;
    let sides = validation_sides(events, settings.validation_fraction);
    let assigned: Vec<usize> = events
        .iter()
        .map(|(id, _)| fold_of(id, settings.folds))
        .collect();
    let folds: Vec<Fold> = (0..k)
        .map(|fold| {
            let mut f = Fold {
                held_out: Vec::new(),
                training: Vec::new(),
                inner: (Vec::new(), Vec::new()),
            };
            for (index, (((_, event), &a), &validation)) in
                events.iter().zip(&assigned).zip(&sides).enumerate()
            {
                if a == fold {
                    f.held_out.push((index, *event));
                } else {
                    f.training.push(*event);
                    // The hash split of the fold's training events, in stored order.
                    if validation {
                        f.inner.1.push(*event);
                    } else {
                        f.inner.0.push(*event);
                    }
                }
            }
            f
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
                None => learner.fit_path_to_score(
                    &fold.inner.0,
                    &fold.inner.1,
                    &settings.hyperparams,
                    fold_seed,
                ),
            };
            let trained_on = fold.training.len();
            for (tally, fitted) in tallies.iter_mut().zip(path) {
                match fitted {
                    Ok(fitted) => {
                        let answers = predict(&fitted, &fold.held_out, trained_on);
                        let c = answers.iter().filter(|h| h.correct).count();
                        tally
                            .fold_accuracies
                            .push(c as f64 / fold.held_out.len() as f64);
                        tally.held_out.extend(answers);
                    }
                    Err(_) => tally.failed = true,
                }
            }
            // Stop once no strength can reach the floor: not even with every remaining answer
            // right, or not by the answers so far, whose accuracy's upper confidence bound
            // lies below it.
            let hopeless = |t: &Tally| {
                let best_case = t.correct() + total - t.held_out.len();
                t.failed
                    || floor.is_some_and(|f| {
                        (best_case as f64) < f * total as f64
                            || wilson_upper(t.correct(), t.held_out.len()) < f
                    })
            };
            if tallies.iter().all(hopeless) {
                break;
            }
        }
        let mut whole = whole.map(Vec::into_iter);
        for (strength, tally) in learner.strengths().iter().zip(tallies) {
            let answered = tally.held_out.len();
            let accuracy =
                (!tally.failed && answered > 0).then(|| tally.correct() as f64 / answered as f64);
            scored.push(Scored {
                score: CandidateScore {
                    learner: learner.name(),
                    strength: *strength,
                    cv_accuracy: accuracy,
                    standard_error: accuracy.map(|_| standard_error(&tally.fold_accuracies)),
                    folds: tally.fold_accuracies.len() as u32,
                    off_policy: None,
                },
                parameters: learner.parameters(),
                complete: answered == total,
                fitted: whole.as_mut().and_then(|w| w.next()).and_then(Result::ok),
                held_out: tally.held_out,
            });
        }
    }
    Ok(scored)
}

/// Standard normal quantile of the race's confidence bound: a candidate whose accuracy would
/// have reached the floor is stopped in about 2 % of races, and then it was within noise of
/// the winner, which is as good by the one-standard-error rule's own measure.
const RACE_Z: f64 = 2.0;

/// Upper Wilson score bound on an accuracy of `correct` of `n`; exactly 1 when every answer
/// so far was right (in floating point the formula can land a hair below it, under a floor of
/// 1), and with no answers yet.
pub(super) fn wilson_upper(correct: usize, n: usize) -> f64 {
    if correct >= n {
        return 1.0;
    }
    let (n, p, z2) = (n as f64, correct as f64 / n as f64, RACE_Z * RACE_Z);
    let centre = p + z2 / (2.0 * n);
    let spread = RACE_Z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    (centre + spread) / (1.0 + z2 / n)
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

//! Gradient ascent on J(θ) = ρ + mean over the batch of π_θ(a|x)·r (`docs/learning.md`).
//!
//! **ρ, "the regularisation term is 1".** We read ρ as the constant 1: it shifts J and leaves
//! the gradient unchanged, so training is plain ascent on the batch mean of π(a|x)·r. The other
//! reading, an L2 penalty −ρ/2·‖θ‖² of strength 1, decays every weight by 10 % a step at
//! learning rate 0.1 while the data's pull on a weight is at most 0.25 × its input; it crushes
//! this 26-parameter network towards constant outputs, which predict the majority action and
//! lose the personal tactic. Both are available ([`Regularization`]); the constant is the
//! default because it is the one that reproduces the paper's TABLE III (see `tactician
//! reproduce` and the tests below).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::Feedback;
use super::hyperparams::{Regularization, ValidHyperparams};
use super::learner::LearnerName;
use super::network::{Policy, Sample};
use super::off_policy::OffPolicyReport;
use super::selection::{CandidateScore, PriorRecord, SelectionMethod};
use super::span::TrainingSpan;
use crate::domain::action::Action;
use crate::domain::context::N_FEATURES;

/// Why training ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The stop rule held: stable and accurate enough on validation.
    Converged,
    /// The step cap was reached.
    StepCap,
}

/// One point of the learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CurvePoint {
    /// Steps taken.
    pub step: u32,
    /// Accuracy on the training set against the implied true actions.
    pub train_accuracy: f64,
    /// Accuracy on the validation set.
    pub validation_accuracy: f64,
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingReport {
    /// Steps taken.
    pub steps: u32,
    /// Why it stopped.
    pub stop_reason: StopReason,
    /// At most `curve_points` evenly spaced points, the last one at the final step.
    pub curve: Vec<CurvePoint>,
    /// Final training accuracy.
    pub train_accuracy: f64,
    /// Final validation accuracy.
    pub validation_accuracy: f64,
    /// Final J(θ) over the whole training set, ρ included; for a logistic learner, minus its
    /// penalised loss per event.
    pub objective: f64,
    /// The learner that made the model (`paper` in rows stored before there were others).
    #[serde(default)]
    pub learner: LearnerName,
    /// How the learner was chosen and the accuracy measured; `split` for a model trained
    /// before there was a choice.
    #[serde(default)]
    pub selection: SelectionMethod,
    /// Every candidate selection scored.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<CandidateScore>,
    /// The population prior blended in, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior: Option<PriorRecord>,
    /// The span of the user's events it was trained on; absent for models from before spans.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub span: Option<TrainingSpan>,
    /// Off-policy estimates for the coin and the model published before (the candidates'
    /// own are in `candidates`); absent for the paper's trainer alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub off_policy: Option<OffPolicyReport>,
}

/// A candidate model and how it was trained.
#[derive(Debug, Clone, PartialEq)]
pub struct Trained {
    /// The final parameters.
    pub policy: Policy,
    /// The run's figures.
    pub report: TrainingReport,
}

/// Data that cannot be trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TrainError {
    /// No training examples after the split.
    #[error("the training set is empty")]
    EmptyTrainingSet,
    /// No validation examples after the split, so accuracy cannot be judged.
    #[error("the validation set is empty")]
    EmptyValidationSet,
    /// The optimisation ended on non-finite parameters.
    #[error("training diverged")]
    Diverged,
    /// Every candidate learner failed to train.
    #[error("no candidate learner could be trained")]
    NoCandidate,
}

/// Inputs and implied true actions, prepared once per run.
struct Labelled {
    xs: Vec<[f64; N_FEATURES]>,
    truth: Vec<Action>,
}

impl Labelled {
    fn new(feedback: &[Feedback]) -> Self {
        Self {
            xs: feedback.iter().map(|f| f.context.normalised()).collect(),
            truth: feedback.iter().map(Feedback::implied_action).collect(),
        }
    }

    fn correct(&self, policy: &Policy) -> u64 {
        self.xs
            .iter()
            .zip(&self.truth)
            .filter(|(x, t)| policy.decide_normalised(x) == **t)
            .count() as u64
    }

    fn accuracy(&self, policy: &Policy) -> f64 {
        self.correct(policy) as f64 / self.xs.len() as f64
    }
}

/// The last `window` validation correct-counts, with exact integer sums so the standard
/// deviation does not drift with rounding.
struct Window {
    counts: Vec<u64>,
    next: usize,
    sum: u128,
    sum_sq: u128,
}

impl Window {
    fn new(size: usize) -> Self {
        Self {
            counts: Vec::with_capacity(size),
            next: 0,
            sum: 0,
            sum_sq: 0,
        }
    }

    fn push(&mut self, count: u64) {
        let c = u128::from(count);
        if self.counts.len() < self.counts.capacity() {
            self.counts.push(count);
        } else {
            let old = u128::from(self.counts[self.next]);
            self.sum -= old;
            self.sum_sq -= old * old;
            self.counts[self.next] = count;
            self.next = (self.next + 1) % self.counts.len();
        }
        self.sum += c;
        self.sum_sq += c * c;
    }

    /// Population standard deviation of the accuracies count / `size`.
    fn sd(&self, size: u64) -> f64 {
        let n = self.counts.len() as u128;
        // n²·m²·var = n·Σc² − (Σc)², exact in integers.
        let scaled = n * self.sum_sq - self.sum * self.sum;
        let denominator = (n * n) as f64 * (size * size) as f64;
        (scaled as f64 / denominator).sqrt()
    }
}

/// The learning curve with an adaptive stride: points every `stride` steps, and when it fills,
/// every other point is dropped and the stride doubles, so it spans the whole run.
struct Curve {
    points: Vec<CurvePoint>,
    stride: u32,
    limit: usize,
}

impl Curve {
    fn wants(&self, step: u32) -> bool {
        step.is_multiple_of(self.stride)
    }

    fn push(&mut self, point: CurvePoint) {
        if self.points.len() == self.limit {
            self.points
                .retain(|p| p.step.is_multiple_of(2 * self.stride));
            self.stride *= 2;
            if !self.wants(point.step) {
                return;
            }
        }
        self.points.push(point);
    }

    /// Makes sure the final step is the last point, still within the limit.
    fn finish(&mut self, last: CurvePoint) {
        if self.points.last().map(|p| p.step) == Some(last.step) {
            return;
        }
        if self.points.len() == self.limit {
            self.points
                .retain(|p| p.step.is_multiple_of(2 * self.stride));
            self.stride *= 2;
        }
        self.points.push(last);
    }
}

/// Trains a candidate from seeded initial weights on `training`, judging it on `validation`.
///
/// The same inputs (in order), settings and seed give the same parameters bit for bit.
pub fn train(
    training: &[Feedback],
    validation: &[Feedback],
    hp: &ValidHyperparams,
    seed: u64,
) -> Result<Trained, TrainError> {
    run(training, validation, hp, seed, Recording::Curve)
}

/// [`train`] without the learning curve (its report holds only the final point): the same
/// parameters bit for bit, for a fit that is only scored, as in a cross-validation fold.
/// The curve's training accuracy every few steps is a fifth of a run's cost.
pub fn train_unrecorded(
    training: &[Feedback],
    validation: &[Feedback],
    hp: &ValidHyperparams,
    seed: u64,
) -> Result<Trained, TrainError> {
    run(training, validation, hp, seed, Recording::FinalPoint)
}

/// What of the learning curve a run keeps.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Recording {
    /// Points along the whole run.
    Curve,
    /// Only the final step.
    FinalPoint,
}

fn run(
    training: &[Feedback],
    validation: &[Feedback],
    hp: &ValidHyperparams,
    seed: u64,
    recording: Recording,
) -> Result<Trained, TrainError> {
    if training.is_empty() {
        return Err(TrainError::EmptyTrainingSet);
    }
    if validation.is_empty() {
        return Err(TrainError::EmptyValidationSet);
    }
    let hp = hp.get();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut policy = Policy::init(&mut rng);

    let samples: Vec<Sample> = training
        .iter()
        .map(|f| Sample {
            x: f.context.normalised(),
            arm: f.action.index(),
            reward: f.reward.value(),
        })
        .collect();
    let train_set = Labelled::new(training);
    let val_set = Labelled::new(validation);
    let val_size = val_set.xs.len() as u64;
    let n = u32::try_from(samples.len()).unwrap_or(u32::MAX);

    let mut window = Window::new(hp.stop_window as usize);
    let mut curve = Curve {
        points: Vec::with_capacity(hp.curve_points as usize),
        stride: hp.step_cap.div_ceil(hp.curve_points).clamp(1, 10),
        limit: hp.curve_points as usize,
    };
    let mut batch = Vec::with_capacity(hp.batch_size as usize);
    let mut stop_reason = StopReason::StepCap;
    let mut steps = 0;
    let mut val_correct = 0;

    for step in 1..=hp.step_cap {
        batch.clear();
        batch.extend((0..hp.batch_size).map(|_| samples[rng.random_range(0..n) as usize]));
        let gradient = policy.gradient(&batch);
        if let Regularization::L2(strength) = hp.regularization {
            policy.decay(hp.learning_rate, strength);
        }
        policy.ascend(&gradient, hp.learning_rate);

        val_correct = val_set.correct(&policy);
        window.push(val_correct);
        steps = step;
        let val_accuracy = val_correct as f64 / val_size as f64;
        if recording == Recording::Curve && curve.wants(step) {
            curve.push(CurvePoint {
                step,
                train_accuracy: train_set.accuracy(&policy),
                validation_accuracy: val_accuracy,
            });
        }
        if step >= hp.stop_window
            && window.sd(val_size) < hp.stop_sd
            && val_accuracy >= hp.stop_min_validation_accuracy
        {
            stop_reason = StopReason::Converged;
            break;
        }
    }

    let train_accuracy = train_set.accuracy(&policy);
    let validation_accuracy = val_correct as f64 / val_size as f64;
    curve.finish(CurvePoint {
        step: steps,
        train_accuracy,
        validation_accuracy,
    });
    let rho = match hp.regularization {
        Regularization::Constant(c) => c,
        Regularization::L2(strength) => {
            -strength / 2.0 * policy.to_vec().iter().map(|p| p * p).sum::<f64>()
        }
    };
    Ok(Trained {
        report: TrainingReport {
            steps,
            stop_reason,
            curve: curve.points,
            train_accuracy,
            validation_accuracy,
            objective: rho + policy.objective(&samples),
            learner: LearnerName::Paper,
            selection: SelectionMethod::Split,
            candidates: Vec::new(),
            prior: None,
            span: None,
            off_policy: None,
        },
        policy,
    })
}

#[cfg(test)]
mod tests;

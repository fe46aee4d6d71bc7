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
use super::network::{Policy, Sample};
use crate::domain::action::Action;
use crate::domain::context::N_FEATURES;

/// How the paper's ρ enters the objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "value")]
pub enum Regularization {
    /// ρ is a constant added to J: no effect on the gradient (the default, ρ = 1).
    Constant(f64),
    /// ρ = −λ/2·‖θ‖², an L2 penalty of strength λ.
    L2(f64),
}

/// Trainer settings as given; [`Hyperparams::validate`] checks them once.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Hyperparams {
    /// Step size of gradient ascent (0.1).
    pub learning_rate: f64,
    /// Examples per step, drawn with replacement (32).
    pub batch_size: u32,
    /// Steps after which training stops regardless (20 000).
    pub step_cap: u32,
    /// Validation accuracies the stop rule looks back over; also the first step it checks (1000).
    pub stop_window: u32,
    /// The stop rule's bound on their population standard deviation (0.01).
    pub stop_sd: f64,
    /// The validation accuracy the stop rule also needs (0.8).
    pub stop_min_validation_accuracy: f64,
    /// The paper's ρ.
    pub regularization: Regularization,
    /// Most points kept in the learning curve (100).
    pub curve_points: u32,
}

impl Default for Hyperparams {
    fn default() -> Self {
        Self {
            learning_rate: 0.1,
            batch_size: 32,
            step_cap: 20_000,
            stop_window: 1000,
            stop_sd: 0.01,
            stop_min_validation_accuracy: 0.8,
            regularization: Regularization::Constant(1.0),
            curve_points: 100,
        }
    }
}

/// A setting that cannot be trained with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} {rule}, got {value}")]
pub struct HyperparamError {
    /// Setting name.
    pub name: &'static str,
    /// The rule it breaks.
    pub rule: &'static str,
    /// The given value.
    pub value: f64,
}

/// Hyperparameters that passed [`Hyperparams::validate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidHyperparams(Hyperparams);

impl ValidHyperparams {
    /// The checked settings.
    pub fn get(&self) -> &Hyperparams {
        &self.0
    }
}

impl Hyperparams {
    /// Checks every setting once, before any training.
    pub fn validate(self) -> Result<ValidHyperparams, HyperparamError> {
        let fail = |name, rule, value: f64| Err(HyperparamError { name, rule, value });
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return fail(
                "learning_rate",
                "must be a positive number",
                self.learning_rate,
            );
        }
        if self.batch_size == 0 {
            return fail("batch_size", "must be at least 1", 0.0);
        }
        if self.step_cap == 0 {
            return fail("step_cap", "must be at least 1", 0.0);
        }
        if self.stop_window == 0 {
            return fail("stop_window", "must be at least 1", 0.0);
        }
        if !(self.stop_sd.is_finite() && self.stop_sd >= 0.0) {
            return fail("stop_sd", "must be a non-negative number", self.stop_sd);
        }
        if !(0.0..=1.0).contains(&self.stop_min_validation_accuracy) {
            let v = self.stop_min_validation_accuracy;
            return fail("stop_min_validation_accuracy", "must be between 0 and 1", v);
        }
        if self.curve_points < 2 {
            return fail(
                "curve_points",
                "must be at least 2",
                f64::from(self.curve_points),
            );
        }
        match self.regularization {
            Regularization::Constant(c) if !c.is_finite() => {
                return fail("regularization", "must be finite", c);
            }
            Regularization::L2(l)
                if !(l.is_finite() && l >= 0.0 && l * self.learning_rate < 1.0) =>
            {
                return fail(
                    "regularization",
                    "L2 strength × learning rate must be in [0, 1)",
                    l,
                );
            }
            _ => {}
        }
        Ok(ValidHyperparams(self))
    }
}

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
    /// Final J(θ) over the whole training set, ρ included.
    pub objective: f64,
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
        if curve.wants(step) {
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
        },
        policy,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::action::Reward;
    use crate::domain::context::paper_grid;
    use crate::learn::split::split_feedback;
    use crate::sim::subjects::{PANEL, run_protocol};

    fn hp() -> ValidHyperparams {
        Hyperparams::default().validate().unwrap()
    }

    /// Both actions in every grid context, answered by a noiseless rule: lane change when the
    /// rear gap is at least 30 m.
    fn noiseless() -> Vec<(String, Feedback)> {
        paper_grid()
            .into_iter()
            .flat_map(|context| {
                Action::ALL.map(|action| {
                    let wanted = if context.values()[1] >= 30.0 {
                        Action::LaneChange
                    } else {
                        Action::LaneKeep
                    };
                    let reward = if action == wanted {
                        Reward::Agree
                    } else {
                        Reward::Disagree
                    };
                    Feedback {
                        context,
                        action,
                        reward,
                    }
                })
            })
            .enumerate()
            .map(|(i, f)| (format!("e{i}"), f))
            .collect()
    }

    #[test]
    fn learns_a_noiseless_rule_and_stops_by_the_stop_rule() {
        let (training, validation) = split_feedback(&noiseless(), 0.2);
        let trained = train(&training, &validation, &hp(), 1).unwrap();
        let r = &trained.report;
        assert_eq!(r.stop_reason, StopReason::Converged);
        assert!(
            r.steps >= 1000,
            "stopped before the window filled: {}",
            r.steps
        );
        assert!(r.validation_accuracy >= 0.95, "{r:?}");
        assert!(r.train_accuracy >= 0.95, "{r:?}");
    }

    #[test]
    fn the_same_inputs_and_seed_give_the_same_model_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let session = run_protocol(&PANEL[0], &mut rng);
        let (training, validation) = split_feedback(&session.feedback, 0.2);
        let a = train(&training, &validation, &hp(), 42).unwrap();
        let b = train(&training, &validation, &hp(), 42).unwrap();
        let bits = |t: &Trained| {
            t.policy
                .to_vec()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.report, b.report);
        let c = train(&training, &validation, &hp(), 43).unwrap();
        assert_ne!(bits(&a), bits(&c));
    }

    #[test]
    fn the_curve_has_at_most_the_limit_of_evenly_spaced_points_ending_at_the_last_step() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let session = run_protocol(&PANEL[3], &mut rng); // inconsistent: runs to the cap
        let (training, validation) = split_feedback(&session.feedback, 0.2);
        let capped = Hyperparams {
            step_cap: 4321,
            ..Hyperparams::default()
        }
        .validate()
        .unwrap();
        let r = train(&training, &validation, &capped, 0).unwrap().report;
        assert_eq!(r.stop_reason, StopReason::StepCap);
        assert_eq!(r.steps, 4321);
        assert!(
            r.curve.len() <= 100 && r.curve.len() >= 50,
            "{}",
            r.curve.len()
        );
        assert_eq!(r.curve.last().map(|p| p.step), Some(4321));
        assert!(r.curve.windows(2).all(|w| w[0].step < w[1].step));
        assert!(
            r.curve
                .iter()
                .all(|p| (0.0..=1.0).contains(&p.train_accuracy))
        );
    }

    #[test]
    fn the_stop_rule_needs_the_accuracy_floor_as_well_as_stability() {
        let (training, validation) = split_feedback(&noiseless(), 0.2);
        let unreachable = Hyperparams {
            stop_min_validation_accuracy: 1.0,
            step_cap: 3000,
            ..Hyperparams::default()
        };
        let r = train(&training, &validation, &unreachable.validate().unwrap(), 1);
        let r = r.unwrap().report;
        // Accuracy 1.0 on validation may be reached; if so, it converged. If not, it capped.
        if r.validation_accuracy < 1.0 {
            assert_eq!(r.stop_reason, StopReason::StepCap);
            assert_eq!(r.steps, 3000);
        } else {
            assert_eq!(r.stop_reason, StopReason::Converged);
        }
    }

    #[test]
    fn reading_rho_as_an_l2_penalty_of_one_crushes_the_model_to_one_action() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let session = run_protocol(&PANEL[0], &mut rng);
        let (training, validation) = split_feedback(&session.feedback, 0.2);
        let constant = train(&training, &validation, &hp(), 7).unwrap();
        let l2 = Hyperparams {
            regularization: Regularization::L2(1.0),
            ..Hyperparams::default()
        };
        let crushed = train(&training, &validation, &l2.validate().unwrap(), 7).unwrap();
        let decisions: std::collections::HashSet<Action> = paper_grid()
            .iter()
            .map(|c| crushed.policy.decide(c))
            .collect();
        assert_eq!(decisions.len(), 1, "L2(1) still separates the grid");
        assert!(
            constant.report.validation_accuracy > crushed.report.validation_accuracy + 0.1,
            "constant {} vs L2 {}",
            constant.report.validation_accuracy,
            crushed.report.validation_accuracy
        );
    }

    #[test]
    fn empty_sets_and_bad_settings_are_refused() {
        let (training, validation) = split_feedback(&noiseless(), 0.2);
        assert_eq!(
            train(&[], &validation, &hp(), 0).unwrap_err(),
            TrainError::EmptyTrainingSet
        );
        assert_eq!(
            train(&training, &[], &hp(), 0).unwrap_err(),
            TrainError::EmptyValidationSet
        );
        let bad = Hyperparams {
            learning_rate: f64::NAN,
            ..Hyperparams::default()
        }
        .validate();
        assert_eq!(bad.unwrap_err().name, "learning_rate");
        let bad = Hyperparams {
            batch_size: 0,
            ..Hyperparams::default()
        }
        .validate();
        assert_eq!(bad.unwrap_err().name, "batch_size");
        let bad = Hyperparams {
            regularization: Regularization::L2(10.0),
            ..Hyperparams::default()
        };
        assert_eq!(bad.validate().unwrap_err().name, "regularization");
    }

    #[test]
    fn the_window_standard_deviation_is_exact() {
        let mut w = Window::new(4);
        for c in [3, 3, 3, 3] {
            w.push(c);
        }
        assert_eq!(w.sd(4), 0.0);
        w.push(1); // window now 3, 3, 3, 1 of 4: accuracies .75 ×3 and .25
        let expected = {
            let xs = [0.75f64, 0.75, 0.75, 0.25];
            let m = xs.iter().sum::<f64>() / 4.0;
            (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 4.0).sqrt()
        };
        assert!((w.sd(4) - expected).abs() < 1e-12);
    }
}

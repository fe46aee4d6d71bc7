//! The trainer's settings, checked once into [`ValidHyperparams`] before any training, so a
//! bad value is refused at start with the rule it breaks (see the ρ discussion in the
//! trainer's module doc for [`Regularization`]).

use serde::{Deserialize, Serialize};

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

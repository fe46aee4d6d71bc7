//! The learning core: plain synchronous Rust with no I/O.
//!
//! - [`learner`]: the learner interface and its implementations; [`model`]: what they train.
//! - [`network`]: the paper's policy network, its forward pass and gradient.
//! - [`features`], [`logistic`]: the logistic learners' feature bases and Newton fit.
//! - [`selection`]: choosing a learner per user by cross-validation.
//! - [`off_policy`]: how often a user would agree with a policy, from decisions logged under
//!   another.
//! - [`trainer`]: gradient ascent on J(θ) with the paper's stop rule; [`hyperparams`]: its
//!   settings, checked once.
//! - [`span`]: which of a user's events to train on when their tastes changed.
//! - [`split`]: the stable, hash-based validation split.
//! - [`consistency`]: the consistency ratio of a user's feedback.
//! - [`gate`]: the consistency gate that decides whether a candidate is published.
//! - [`evaluation`]: accuracies and the cross-user matrix of the paper's TABLE III.

pub mod answer_bias;
pub mod consistency;
pub mod ensemble;
pub mod evaluation;
pub mod features;
pub mod gate;
pub mod hyperparams;
pub mod learner;
pub mod logistic;
pub mod model;
pub mod network;
pub mod off_policy;
#[cfg(test)]
mod properties;
pub mod seeds;
pub mod selection;
pub mod span;
pub mod split;
pub mod trainer;

use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;

/// One feedback trial: the car did `action` in `context`, the user answered `reward`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedback {
    /// The traffic context.
    pub context: Context,
    /// The action the car took.
    pub action: Action,
    /// The user's answer.
    pub reward: Reward,
    /// The logging policy's probability of `action`, when known: from the decision the
    /// feedback redeems. Unknown for feedback given as context and action, and for events
    /// stored before propensities were kept.
    pub propensity: Option<f64>,
}

impl Feedback {
    /// The action the user wanted (`docs/decision-space.md`).
    pub fn implied_action(&self) -> Action {
        self.reward.implied_action(self.action)
    }
}

/// One demonstration: the user designated `action` in `context` (the test set).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demonstration {
    /// The traffic context.
    pub context: Context,
    /// The user's own choice.
    pub action: Action,
}

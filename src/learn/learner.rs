//! The learner interface and its implementations (`docs/learning.md`, "Learners").
//!
//! - `paper`: the paper's network and trainer, unchanged; it ignores importance weights, as
//!   the paper does, and holds part of its data out for its stop rule.
//! - `additive`: logistic regression on one piecewise-linear curve per feature: thresholds on
//!   each feature and their conjunctions.
//! - `grid`: logistic regression on a trilinear grid: features interact, boundaries bend.
//!
//! Both logistic learners weight each event by its inverse logged propensity (clipped) and
//! are regularised by a roughness penalty whose strength model selection chooses.

mod paper;
mod penalised;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::Feedback;
use super::features::Basis;
use super::hyperparams::ValidHyperparams;
use super::model::Model;
use super::trainer::{TrainError, TrainingReport};
use paper::PaperLearner;
use penalised::PenalisedLogistic;

/// Largest importance weight: an event logged with propensity below 1/20 counts as 1/20.
pub const MAX_IMPORTANCE_WEIGHT: f64 = 20.0;

/// A learner's name, as settings and the API spell it.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Default,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum LearnerName {
    /// The paper's network and trainer.
    #[default]
    Paper,
    /// Logistic regression, one curve per feature.
    Additive,
    /// Logistic regression on a trilinear grid.
    Grid,
}

impl LearnerName {
    /// Every learner, in the order `all` lists them.
    pub const ALL: [Self; 3] = [Self::Paper, Self::Additive, Self::Grid];

    /// The name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Additive => "additive",
            Self::Grid => "grid",
        }
    }

    /// The implementation.
    pub fn learner(self) -> &'static dyn Learner {
        match self {
            Self::Paper => &PaperLearner,
            Self::Additive => &PenalisedLogistic(Basis::Additive),
            Self::Grid => &PenalisedLogistic(Basis::Grid),
        }
    }

    /// The feature basis of a logistic learner.
    pub fn basis(self) -> Option<Basis> {
        match self {
            Self::Paper => None,
            Self::Additive => Some(Basis::Additive),
            Self::Grid => Some(Basis::Grid),
        }
    }

    /// The logistic learner of a basis.
    pub fn of_basis(basis: Basis) -> Self {
        match basis {
            Basis::Additive => Self::Additive,
            Basis::Grid => Self::Grid,
        }
    }
}

impl fmt::Display for LearnerName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for LearnerName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|l| l.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|l| l.as_str()).collect();
                format!(
                    "unknown learner {s:?} (expected {} or all)",
                    names.join(", ")
                )
            })
    }
}

/// Parses `--learners`: `all`, or a comma list of distinct names.
pub fn parse_learners(list: &str) -> Result<Vec<LearnerName>, String> {
    if list.trim() == "all" {
        return Ok(LearnerName::ALL.to_vec());
    }
    let mut learners = Vec::new();
    for name in list.split(',') {
        let learner: LearnerName = name.trim().parse()?;
        if learners.contains(&learner) {
            return Err(format!("learner {learner} is listed twice"));
        }
        learners.push(learner);
    }
    Ok(learners)
}

/// A trained model and how its training went.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    /// The model.
    pub model: Model,
    /// The run's figures.
    pub report: TrainingReport,
}

/// What every learner offers model selection.
pub trait Learner: Sync {
    /// Its name.
    fn name(&self) -> LearnerName;
    /// Its number of parameters: fewer is simpler for the one-standard-error rule.
    fn parameters(&self) -> usize;
    /// The regularisation strengths selection tries, strongest first; `[None]` for a learner
    /// without one.
    fn strengths(&self) -> &'static [Option<f64>];
    /// Whether it needs a held-out set of its own to decide when to stop.
    fn holds_out(&self) -> bool;
    /// Trains on `training`, judging its stop rule on `held_out` when it [holds
    /// out](Learner::holds_out). Deterministic: the same inputs and seed give the same model
    /// bit for bit.
    fn fit(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        strength: Option<f64>,
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Result<Fitted, TrainError>;
    /// Fits at each of [`Learner::strengths`] in order, the regularisation path: a learner
    /// may share work along it (the logistic learners prepare their features once and start
    /// each fit from the previous optimum).
    fn fit_path(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Vec<Result<Fitted, TrainError>> {
        self.strengths()
            .iter()
            .map(|s| self.fit(training, held_out, *s, hyperparams, seed))
            .collect()
    }
    /// [`Learner::fit`] for a model that is never published itself (a Thompson member): the
    /// same model, but a learner may skip what only a published model reports.
    fn fit_unreported(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        strength: Option<f64>,
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Result<Fitted, TrainError> {
        self.fit(training, held_out, strength, hyperparams, seed)
    }
    /// [`Learner::fit_path`] for fits that are only scored, never published (a fold's): the
    /// same models, but a learner may skip what only a published model reports.
    fn fit_path_to_score(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Vec<Result<Fitted, TrainError>> {
        self.fit_path(training, held_out, hyperparams, seed)
    }
    /// [`Learner::fit_path`] on a subset of the data of an earlier path `near` (a fold of the
    /// data `near` was fitted on): a learner may start each fit from `near`'s.
    fn fit_path_near(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        hyperparams: &ValidHyperparams,
        seed: u64,
        near: &[Result<Fitted, TrainError>],
    ) -> Vec<Result<Fitted, TrainError>> {
        let _ = near;
        self.fit_path(training, held_out, hyperparams, seed)
    }
}

/// The weight of an event in a logistic fit: 1/p for a known logged propensity p, clipped
/// at [`MAX_IMPORTANCE_WEIGHT`]; 1 when unknown.
pub fn importance_weight(propensity: Option<f64>) -> f64 {
    match propensity {
        Some(p) if p > 0.0 && p.is_finite() => (1.0 / p).min(MAX_IMPORTANCE_WEIGHT),
        _ => 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learner_lists_parse_all_names_and_refuse_unknown_or_repeated_ones() {
        assert_eq!(parse_learners("all").unwrap(), LearnerName::ALL.to_vec());
        assert_eq!(
            parse_learners("grid,paper").unwrap(),
            vec![LearnerName::Grid, LearnerName::Paper]
        );
        assert!(parse_learners("paper,paper").unwrap_err().contains("twice"));
        assert!(
            parse_learners("spline")
                .unwrap_err()
                .contains("unknown learner")
        );
        assert!(parse_learners("").is_err());
    }

    #[test]
    fn the_paper_network_is_the_simplest_learner() {
        let params: Vec<usize> = LearnerName::ALL
            .iter()
            .map(|l| l.learner().parameters())
            .collect();
        assert!(params[0] < params[1] && params[1] < params[2], "{params:?}");
    }

    #[test]
    fn importance_weights_invert_and_clip_propensities() {
        assert_eq!(importance_weight(None), 1.0);
        assert_eq!(importance_weight(Some(0.5)), 2.0);
        assert_eq!(importance_weight(Some(1.0)), 1.0);
        assert_eq!(importance_weight(Some(0.001)), MAX_IMPORTANCE_WEIGHT);
        assert_eq!(importance_weight(Some(0.0)), 1.0);
    }
}

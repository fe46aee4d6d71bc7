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

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::Feedback;
use super::features::Basis;
use super::hyperparams::ValidHyperparams;
use super::logistic::Problem;
use super::model::{LogisticModel, Model};
use super::network::Policy;
use super::selection::SelectionMethod;
use super::trainer::{StopReason, TrainError, TrainingReport, train};
use crate::domain::action::Action;

/// Largest importance weight: an event logged with propensity below 1/20 counts as 1/20.
pub const MAX_IMPORTANCE_WEIGHT: f64 = 20.0;

/// Strengths of the roughness penalty that selection tries, strongest first.
const LOGISTIC_STRENGTHS: [Option<f64>; 3] = [Some(10.0), Some(1.0), Some(0.1)];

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
}

/// The paper's learner: [`train`] on the network.
struct PaperLearner;

impl Learner for PaperLearner {
    fn name(&self) -> LearnerName {
        LearnerName::Paper
    }
    fn parameters(&self) -> usize {
        Policy::PARAMS
    }
    fn strengths(&self) -> &'static [Option<f64>] {
        &[None]
    }
    fn holds_out(&self) -> bool {
        true
    }
    fn fit(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        _strength: Option<f64>,
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Result<Fitted, TrainError> {
        let trained = train(training, held_out, hyperparams, seed)?;
        Ok(Fitted {
            model: Model::Paper(trained.policy),
            report: trained.report,
        })
    }
}

/// Logistic regression on a basis, weighted by importance and penalised for roughness.
struct PenalisedLogistic(Basis);

/// The weight of an event in a logistic fit: 1/p for a known logged propensity p, clipped
/// at [`MAX_IMPORTANCE_WEIGHT`]; 1 when unknown.
pub fn importance_weight(propensity: Option<f64>) -> f64 {
    match propensity {
        Some(p) if p > 0.0 && p.is_finite() => (1.0 / p).min(MAX_IMPORTANCE_WEIGHT),
        _ => 1.0,
    }
}

fn accuracy(model: &Model, feedback: &[Feedback]) -> f64 {
    if feedback.is_empty() {
        return 0.0;
    }
    let correct = feedback
        .iter()
        .filter(|f| model.decide(&f.context) == f.implied_action())
        .count();
    correct as f64 / feedback.len() as f64
}

impl Learner for PenalisedLogistic {
    fn name(&self) -> LearnerName {
        LearnerName::of_basis(self.0)
    }
    fn parameters(&self) -> usize {
        self.0.len()
    }
    fn strengths(&self) -> &'static [Option<f64>] {
        &LOGISTIC_STRENGTHS
    }
    fn holds_out(&self) -> bool {
        false
    }
    fn fit(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        strength: Option<f64>,
        _hyperparams: &ValidHyperparams,
        _seed: u64,
    ) -> Result<Fitted, TrainError> {
        if training.is_empty() {
            return Err(TrainError::EmptyTrainingSet);
        }
        let basis = self.0;
        let rows: Vec<_> = training
            .iter()
            .map(|f| basis.row(&f.context.normalised()))
            .collect();
        let labels: Vec<f64> = training
            .iter()
            .map(|f| f64::from(u8::from(f.implied_action() == Action::LaneChange)))
            .collect();
        // Normalised to mean 1, so the penalty's strength means the same whatever the
        // logging policy was.
        let mut weights: Vec<f64> = training
            .iter()
            .map(|f| importance_weight(f.propensity))
            .collect();
        let mean = weights.iter().sum::<f64>() / weights.len() as f64;
        weights.iter_mut().for_each(|w| *w /= mean);
        let penalty = basis.penalty();
        let problem = Problem {
            rows: &rows,
            labels: &labels,
            weights: &weights,
            penalty: &penalty,
            dim: basis.len(),
        };
        let fit = problem.fit(strength.unwrap_or(1.0), &vec![0.0; basis.len()]);
        let model = Model::Logistic(Arc::new(
            LogisticModel::new(basis, fit.weights).map_err(|_| TrainError::Diverged)?,
        ));
        let train_accuracy = accuracy(&model, training);
        let validation_accuracy = if held_out.is_empty() {
            train_accuracy
        } else {
            accuracy(&model, held_out)
        };
        Ok(Fitted {
            report: TrainingReport {
                steps: fit.iterations,
                stop_reason: if fit.converged {
                    StopReason::Converged
                } else {
                    StopReason::StepCap
                },
                curve: Vec::new(),
                train_accuracy,
                validation_accuracy,
                objective: -fit.loss / training.len() as f64,
                learner: self.name(),
                selection: SelectionMethod::Split,
                candidates: Vec::new(),
            },
            model,
        })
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

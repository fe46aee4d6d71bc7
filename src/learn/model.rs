//! A trained model of any learner: what is stored, published and served.
//!
//! The paper's network keeps its own serialised form (`{"format":1,"params":[…]}`), so rows
//! written before there were other learners read back unchanged; every other learner's form
//! names it (`{"learner":"additive","format":1,"weights":[…]}`).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::features::Basis;
use super::learner::LearnerName;
use super::logistic::sigmoid;
use super::network::{Policy, Scores};
use crate::domain::action::Action;
use crate::domain::context::{Context, N_FEATURES};

/// Version of the logistic learners' serialised form.
const LOGISTIC_FORMAT: u32 = 1;

/// A trained model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Stored", into = "Stored")]
pub enum Model {
    /// The paper's 3-4-2 network.
    Paper(Policy),
    /// Logistic regression on a feature basis; shared, since the serving cache hands out
    /// copies on every decision.
    Logistic(Arc<LogisticModel>),
}

/// Logistic regression weights on a [`Basis`].
#[derive(Debug, Clone, PartialEq)]
pub struct LogisticModel {
    basis: Basis,
    weights: Vec<f64>,
}

impl LogisticModel {
    /// A model from weights of the basis's length, all finite.
    pub fn new(basis: Basis, weights: Vec<f64>) -> Result<Self, String> {
        if weights.len() != basis.len() || weights.iter().any(|w| !w.is_finite()) {
            return Err(format!(
                "a {basis:?} model needs {} finite weights, got {}",
                basis.len(),
                weights.len()
            ));
        }
        Ok(Self { basis, weights })
    }

    /// The logit of lane_change being the wanted action.
    pub fn logit(&self, x: &[f64; N_FEATURES]) -> f64 {
        self.basis.row(x).dot(&self.weights)
    }

    /// The basis.
    pub fn basis(&self) -> Basis {
        self.basis
    }

    /// The weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
}

impl Model {
    /// Which learner made it.
    pub fn learner(&self) -> LearnerName {
        match self {
            Self::Paper(_) => LearnerName::Paper,
            Self::Logistic(m) => LearnerName::of_basis(m.basis),
        }
    }

    /// Number of parameters.
    pub fn parameters(&self) -> usize {
        match self {
            Self::Paper(_) => Policy::PARAMS,
            Self::Logistic(m) => m.weights.len(),
        }
    }

    /// Scores for a normalised input: the network's two outputs, or for a logistic model the
    /// probability that each arm is the one the user wants.
    pub fn scores_normalised(&self, x: &[f64; N_FEATURES]) -> Scores {
        match self {
            Self::Paper(p) => {
                let [lane_change, lane_keep] = p.forward(x);
                Scores {
                    lane_change,
                    lane_keep,
                }
            }
            Self::Logistic(m) => {
                let z = m.logit(x);
                Scores {
                    lane_change: sigmoid(z),
                    lane_keep: sigmoid(-z),
                }
            }
        }
    }

    /// Scores for a context.
    pub fn scores(&self, context: &Context) -> Scores {
        self.scores_normalised(&context.normalised())
    }

    /// The decision and the scores for a context, computed once.
    pub fn evaluate(&self, context: &Context) -> (Action, Scores) {
        let x = context.normalised();
        match self {
            Self::Paper(p) => {
                let [lane_change, lane_keep] = p.forward(&x);
                let scores = Scores {
                    lane_change,
                    lane_keep,
                };
                (scores.decision(), scores)
            }
            Self::Logistic(m) => {
                let z = m.logit(&x);
                let action = if z > 0.0 {
                    Action::LaneChange
                } else {
                    Action::LaneKeep
                };
                let scores = Scores {
                    lane_change: sigmoid(z),
                    lane_keep: sigmoid(-z),
                };
                (action, scores)
            }
        }
    }

    /// The decision for a normalised input; a tie goes to `lane_keep`.
    pub fn decide_normalised(&self, x: &[f64; N_FEATURES]) -> Action {
        match self {
            Self::Paper(p) => p.decide_normalised(x),
            Self::Logistic(m) => {
                if m.logit(x) > 0.0 {
                    Action::LaneChange
                } else {
                    Action::LaneKeep
                }
            }
        }
    }

    /// The decision for a context.
    pub fn decide(&self, context: &Context) -> Action {
        self.decide_normalised(&context.normalised())
    }
}

/// The serialised forms.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum Stored {
    Named {
        learner: LearnerName,
        format: u32,
        weights: Vec<f64>,
    },
    Paper(Policy),
}

impl From<Model> for Stored {
    fn from(model: Model) -> Self {
        match model {
            Model::Paper(p) => Stored::Paper(p),
            Model::Logistic(m) => Stored::Named {
                learner: LearnerName::of_basis(m.basis),
                format: LOGISTIC_FORMAT,
                weights: m.weights.clone(),
            },
        }
    }
}

impl TryFrom<Stored> for Model {
    type Error = String;
    fn try_from(stored: Stored) -> Result<Self, String> {
        match stored {
            Stored::Paper(p) => Ok(Model::Paper(p)),
            Stored::Named {
                learner,
                format,
                weights,
            } => {
                if format != LOGISTIC_FORMAT {
                    return Err(format!(
                        "{learner} model format {format} is not supported (expected {LOGISTIC_FORMAT})"
                    ));
                }
                let basis = learner
                    .basis()
                    .ok_or_else(|| format!("a {learner} model is stored in the paper's form"))?;
                Ok(Model::Logistic(Arc::new(LogisticModel::new(
                    basis, weights,
                )?)))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn a_paper_model_keeps_the_networks_serialised_form() {
        let policy = Policy::init(&mut ChaCha8Rng::seed_from_u64(3));
        let model = Model::Paper(policy);
        let text = serde_json::to_string(&model).unwrap();
        assert_eq!(text, serde_json::to_string(&policy).unwrap());
        let back: Model = serde_json::from_str(&text).unwrap();
        assert_eq!(back, model);
    }

    #[test]
    fn a_logistic_model_round_trips_bit_for_bit_and_checks_its_form() {
        let weights: Vec<f64> = (0..Basis::Grid.len())
            .map(|i| i as f64 / 7.0 - 3.1)
            .collect();
        let model = Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Grid, weights.clone()).unwrap(),
        ));
        let text = serde_json::to_string(&model).unwrap();
        assert!(text.starts_with(r#"{"learner":"grid","format":1,"weights":["#));
        let back: Model = serde_json::from_str(&text).unwrap();
        assert_eq!(back, model);
        for bad in [
            r#"{"learner":"grid","format":2,"weights":[]}"#,
            r#"{"learner":"grid","format":1,"weights":[1.0]}"#,
            r#"{"learner":"paper","format":1,"weights":[1.0]}"#,
            r#"{"learner":"spline","format":1,"weights":[1.0]}"#,
        ] {
            assert!(serde_json::from_str::<Model>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_logistic_decision_follows_the_sign_of_the_logit_and_a_tie_keeps_the_lane() {
        let zero = Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Additive, vec![0.0; Basis::Additive.len()]).unwrap(),
        ));
        assert_eq!(zero.decide_normalised(&[0.2, 0.5, 0.5]), Action::LaneKeep);
        let scores = zero.scores_normalised(&[0.2, 0.5, 0.5]);
        assert_eq!((scores.lane_change, scores.lane_keep), (0.5, 0.5));
        let change = Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Additive, vec![0.1; Basis::Additive.len()]).unwrap(),
        ));
        assert_eq!(
            change.decide_normalised(&[0.2, 0.5, 0.5]),
            Action::LaneChange
        );
        assert!(change.scores_normalised(&[0.2, 0.5, 0.5]).lane_change > 0.5);
    }
}

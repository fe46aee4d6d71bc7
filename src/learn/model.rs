//! A trained model of any learner: what is stored, published and served.
//!
//! The paper's network keeps its own serialised form (`{"format":1,"params":[…]}`), so rows
//! written before there were other learners read back unchanged; every other learner's form
//! names it (`{"learner":"additive","format":1,"weights":[…]}`), and a blend holds its
//! personal model beside a frozen copy of the population model
//! (`{"personal":{…},"prior":{"population_version":3,"weight":0.8,"population":{…}}}`).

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
    /// A personal model with the population as its prior.
    Blend(Arc<Blend>),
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

/// A personal model blended with a frozen copy of the population model it was trained
/// beside: the population as a prior, worth a number of events chosen by cross-validation.
#[derive(Debug, Clone, PartialEq)]
pub struct Blend {
    /// The user's own model.
    pub personal: Model,
    /// The population model at training time.
    pub population: Model,
    /// Its version.
    pub population_version: i64,
    /// The personal model's share of the preference, in (0, 1): n / (n + k) for n training
    /// events and a prior worth k.
    pub weight: f64,
}

impl Model {
    /// Which learner made it (the personal one of a blend).
    pub fn learner(&self) -> LearnerName {
        match self {
            Self::Paper(_) => LearnerName::Paper,
            Self::Logistic(m) => LearnerName::of_basis(m.basis),
            Self::Blend(b) => b.personal.learner(),
        }
    }

    /// Number of parameters (the personal model's of a blend).
    pub fn parameters(&self) -> usize {
        match self {
            Self::Paper(_) => Policy::PARAMS,
            Self::Logistic(m) => m.weights.len(),
            Self::Blend(b) => b.personal.parameters(),
        }
    }

    /// The decision and scores for a normalised input: the network's two outputs, or for
    /// the other models the probability that each arm is the one the user wants. A tie goes
    /// to `lane_keep`.
    pub fn evaluate_normalised(&self, x: &[f64; N_FEATURES]) -> (Action, Scores) {
        match self {
            Self::Paper(p) => {
                let [lane_change, lane_keep] = p.forward(x);
                let scores = Scores {
                    lane_change,
                    lane_keep,
                };
                (scores.decision(), scores)
            }
            Self::Logistic(m) => {
                let z = m.logit(x);
                let scores = Scores {
                    lane_change: sigmoid(z),
                    lane_keep: sigmoid(-z),
                };
                (
                    if z > 0.0 {
                        Action::LaneChange
                    } else {
                        Action::LaneKeep
                    },
                    scores,
                )
            }
            Self::Blend(b) => {
                let p = blend(
                    b.weight,
                    b.personal.preference_normalised(x),
                    b.population.preference_normalised(x),
                );
                (
                    preferred(p),
                    Scores {
                        lane_change: p,
                        lane_keep: 1.0 - p,
                    },
                )
            }
        }
    }

    /// The probability that `lane_change` is the action the user wants: a logistic model's
    /// output, the mean of the network's `lane_change` output and its `lane_keep` output's
    /// complement (a consistent user agrees with exactly one arm).
    pub fn preference_normalised(&self, x: &[f64; N_FEATURES]) -> f64 {
        match self {
            Self::Paper(p) => {
                let [lane_change, lane_keep] = p.forward(x);
                (lane_change + 1.0 - lane_keep) / 2.0
            }
            Self::Logistic(m) => sigmoid(m.logit(x)),
            Self::Blend(b) => blend(
                b.weight,
                b.personal.preference_normalised(x),
                b.population.preference_normalised(x),
            ),
        }
    }

    /// The decision and scores for a context, computed once.
    pub fn evaluate(&self, context: &Context) -> (Action, Scores) {
        self.evaluate_normalised(&context.normalised())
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
            Self::Blend(_) => self.evaluate_normalised(x).0,
        }
    }

    /// The decision for a context.
    pub fn decide(&self, context: &Context) -> Action {
        self.decide_normalised(&context.normalised())
    }
}

/// The blended preference: `weight` of the personal one, the rest the population's.
pub fn blend(weight: f64, personal: f64, population: f64) -> f64 {
    weight * personal + (1.0 - weight) * population
}

/// The action a preference for `lane_change` picks; one half is a tie, kept in lane.
pub fn preferred(preference: f64) -> Action {
    if preference > 0.5 {
        Action::LaneChange
    } else {
        Action::LaneKeep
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
    Blended {
        personal: Box<Model>,
        prior: StoredPrior,
    },
    Paper(Policy),
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredPrior {
    population_version: i64,
    weight: f64,
    population: Box<Model>,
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
            Model::Blend(b) => Stored::Blended {
                personal: Box::new(b.personal.clone()),
                prior: StoredPrior {
                    population_version: b.population_version,
                    weight: b.weight,
                    population: Box::new(b.population.clone()),
                },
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
            Stored::Blended { personal, prior } => {
                if matches!(*personal, Model::Blend(_))
                    || matches!(*prior.population, Model::Blend(_))
                {
                    return Err("a blend of blends is not a model".into());
                }
                if !(prior.weight > 0.0 && prior.weight <= 1.0) {
                    return Err(format!(
                        "a blend's weight must be in (0, 1], got {}",
                        prior.weight
                    ));
                }
                Ok(Model::Blend(Arc::new(Blend {
                    personal: *personal,
                    population: *prior.population,
                    population_version: prior.population_version,
                    weight: prior.weight,
                })))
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
        let scores = zero.evaluate_normalised(&[0.2, 0.5, 0.5]).1;
        assert_eq!((scores.lane_change, scores.lane_keep), (0.5, 0.5));
        let change = Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Additive, vec![0.1; Basis::Additive.len()]).unwrap(),
        ));
        assert_eq!(
            change.decide_normalised(&[0.2, 0.5, 0.5]),
            Action::LaneChange
        );
        assert!(change.evaluate_normalised(&[0.2, 0.5, 0.5]).1.lane_change > 0.5);
    }

    #[test]
    fn a_blend_mixes_preferences_by_its_weight_and_round_trips() {
        let constant = |value: f64| {
            Model::Logistic(Arc::new(
                LogisticModel::new(Basis::Additive, vec![value; Basis::Additive.len()]).unwrap(),
            ))
        };
        // Personal leans to lane_change (logit 3 × 0.2 = 0.6), population to lane_keep (−3).
        let (personal, population) = (constant(0.2), constant(-1.0));
        let x = [0.3, 0.6, 0.5];
        let (p, q) = (
            personal.preference_normalised(&x),
            population.preference_normalised(&x),
        );
        for (weight, expected) in [(0.9, Action::LaneChange), (0.2, Action::LaneKeep)] {
            let model = Model::Blend(Arc::new(Blend {
                personal: personal.clone(),
                population: population.clone(),
                population_version: 4,
                weight,
            }));
            let (action, scores) = model.evaluate_normalised(&x);
            assert_eq!(action, expected);
            assert!((scores.lane_change - (weight * p + (1.0 - weight) * q)).abs() < 1e-15);
            assert_eq!(model.learner(), LearnerName::Additive);
            let text = serde_json::to_string(&model).unwrap();
            assert!(text.contains(r#""population_version":4"#), "{text}");
            assert_eq!(serde_json::from_str::<Model>(&text).unwrap(), model);
        }
        let nested = r#"{"personal":{"personal":{"format":1,"params":[]},"prior":{}},"prior":{}}"#;
        assert!(serde_json::from_str::<Model>(nested).is_err());
    }
}

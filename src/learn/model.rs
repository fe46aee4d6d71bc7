//! A trained model of any learner: what is stored, published and served.
//!
//! The paper's network keeps its own serialised form (`{"format":1,"params":[…]}`), so rows
//! written before there were other learners read back unchanged; every other learner's form
//! names it (`{"learner":"additive","format":1,"weights":[…]}`), and a blend holds its
//! personal model beside a frozen copy of the population model
//! (`{"personal":{…},"prior":{"population_version":3,"weight":0.8,"population":{…}}}`), and
//! a model with its Thompson-sampling ensemble holds the members' parameters beside it
//! (`{"model":{…},"members":[[…],…]}`).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::ensemble::{Ensemble, Votes};
use super::features::{Basis, Prepared};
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
    /// The paper's 3-4-2 network; shared like the others, so that a model of any kind is two
    /// words wherever it is held (a served model, a blend's two, an ensemble's), not the
    /// network's 26 numbers.
    Paper(Arc<Policy>),
    /// Logistic regression on a feature basis; shared, since the serving cache hands out
    /// copies on every decision.
    Logistic(Arc<LogisticModel>),
    /// A personal model with the population as its prior.
    Blend(Arc<Blend>),
    /// A model with the bootstrap members Thompson sampling draws from; it decides and
    /// scores as its model does.
    Ensemble(Arc<Ensemble>),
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
    /// The population model a blend (or an ensemble's blend) was trained beside, and its
    /// version.
    pub fn prior(&self) -> Option<(i64, &Model)> {
        match self {
            Self::Blend(b) => Some((b.population_version, &b.population)),
            Self::Ensemble(e) => e.model.prior(),
            Self::Paper(_) | Self::Logistic(_) => None,
        }
    }

    /// The same model with `population`, equal to its prior, as the prior: lets the serving
    /// cache hold one copy of a population version many users' models were blended with.
    pub fn sharing_prior(&self, population: &Model) -> Model {
        match self {
            Self::Blend(b) => Self::Blend(Arc::new(Blend {
                population: population.clone(),
                ..(**b).clone()
            })),
            Self::Ensemble(e) => {
                Self::Ensemble(Arc::new(e.with_model(e.model.sharing_prior(population))))
            }
            Self::Paper(_) | Self::Logistic(_) => self.clone(),
        }
    }

    /// The paper's network as a model.
    pub fn paper(policy: Policy) -> Self {
        Self::Paper(Arc::new(policy))
    }

    /// Which learner made it (the personal one of a blend).
    pub fn learner(&self) -> LearnerName {
        match self {
            Self::Paper(_) => LearnerName::Paper,
            Self::Logistic(m) => LearnerName::of_basis(m.basis),
            Self::Blend(b) => b.personal.learner(),
            Self::Ensemble(e) => e.model.learner(),
        }
    }

    /// Number of parameters (the personal model's of a blend).
    pub fn parameters(&self) -> usize {
        match self {
            Self::Paper(_) => Policy::PARAMS,
            Self::Logistic(m) => m.weights.len(),
            Self::Blend(b) => b.personal.parameters(),
            Self::Ensemble(e) => e.model.parameters(),
        }
    }

    /// The model without its ensemble: what decides greedily, and what a blend freezes as
    /// its prior.
    pub fn greedy(&self) -> &Model {
        match self {
            Self::Ensemble(e) => &e.model,
            other => other,
        }
    }

    /// How the ensemble's members vote in a normalised context; `None` without an ensemble.
    pub fn votes_normalised(&self, x: &[f64; N_FEATURES]) -> Option<Votes> {
        match self {
            Self::Ensemble(e) => Some(e.votes_normalised(x)),
            _ => None,
        }
    }

    /// The ensemble's members, 0 without one.
    pub fn members(&self) -> usize {
        match self {
            Self::Ensemble(e) => e.members(),
            _ => 0,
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
                (logit_arm(z), scores)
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
            Self::Ensemble(e) => e.model.evaluate_normalised(x),
        }
    }

    /// The probability that `lane_change` is the action the user wants: a logistic model's
    /// output, the mean of the network's `lane_change` output and its `lane_keep` output's
    /// complement (a consistent user agrees with exactly one arm).
    pub fn preference_normalised(&self, x: &[f64; N_FEATURES]) -> f64 {
        match self {
            Self::Paper(p) => p.preference_normalised(x),
            Self::Logistic(m) => sigmoid(m.logit(x)),
            Self::Blend(b) => blend(
                b.weight,
                b.personal.preference_normalised(x),
                b.population.preference_normalised(x),
            ),
            Self::Ensemble(e) => e.model.preference_normalised(x),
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
            Self::Logistic(m) => logit_arm(m.logit(x)),
            Self::Blend(_) => self.evaluate_normalised(x).0,
            Self::Ensemble(e) => e.model.decide_normalised(x),
        }
    }

    /// The decision for a prepared context, the same as [`Model::decide_normalised`]: a
    /// logistic model's is a dot product with the row computed once for every model.
    pub fn decide_prepared(&self, c: &Prepared) -> Action {
        match self {
            Self::Logistic(m) => logit_arm(c.row(m.basis).dot(&m.weights)),
            Self::Ensemble(e) => e.model.decide_prepared(c),
            Self::Paper(_) | Self::Blend(_) => self.decide_normalised(&c.x),
        }
    }

    /// The decision for a context.
    pub fn decide(&self, context: &Context) -> Action {
        self.decide_normalised(&context.normalised())
    }
}

/// A logistic model's arm for its logit: `lane_change` above 0, a tie to `lane_keep`.
fn logit_arm(z: f64) -> Action {
    if z > 0.0 {
        Action::LaneChange
    } else {
        Action::LaneKeep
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
    Ensembled {
        model: Box<Model>,
        members: Vec<Vec<f32>>,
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
            Model::Paper(p) => Stored::Paper(*p),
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
            Model::Ensemble(e) => Stored::Ensembled {
                model: Box::new(e.model.clone()),
                members: e.member_params().map(<[f32]>::to_vec).collect(),
            },
        }
    }
}

impl TryFrom<Stored> for Model {
    type Error = String;
    fn try_from(stored: Stored) -> Result<Self, String> {
        match stored {
            Stored::Paper(p) => Ok(Model::paper(p)),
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
                let nested = |m: &Model| matches!(m, Model::Blend(_) | Model::Ensemble(_));
                if nested(&personal) || nested(&prior.population) {
                    return Err("a blend holds plain models only".into());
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
            Stored::Ensembled { model, members } => Ok(Model::Ensemble(Arc::new(
                Ensemble::from_params(*model, members)?,
            ))),
        }
    }
}

#[cfg(test)]
mod tests;

//! A published model with its Thompson-sampling ensemble (`docs/exploration.md`, "Thompson
//! sampling").
//!
//! The members are the winning learner refit, at the winner's strength, on seeded bootstrap
//! resamples of the same events; their spread is the model's uncertainty, so a decision that
//! explores draws one member and takes its arm. Members are the personal part alone: a blended
//! model's members share its population model and weight, and a logistic model's members share
//! the context's feature row, so scoring all of them costs one row and a short dot product
//! each. Parameters are stored as `f32` (the greedy model keeps `f64`): members only vote, and
//! halving them keeps a fleet's ensembles in memory.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::logistic::sigmoid;
use super::model::{Model, blend, preferred};
use super::network::Policy;
use crate::domain::action::Action;
use crate::domain::context::N_FEATURES;

/// Largest number of members `--ensemble-size` allows.
pub const MAX_MEMBERS: usize = 64;
/// Largest bootstrap resample: a population trained on a million events draws members from
/// resamples of this size, which keeps their cost and memory bounded (and, if anything,
/// widens their spread).
pub const MAX_RESAMPLE: usize = 20_000;

/// A model and the bootstrap members that vote beside it.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    /// The model fitted on all the data: the greedy arm and the scores.
    pub model: Model,
    /// Parameters per member.
    width: usize,
    /// The members' parameters, member after member.
    params: Box<[f32]>,
}

/// How an ensemble votes in one context.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Votes {
    /// Members whose arm is `lane_change`.
    pub lane_change: u32,
    /// Members.
    pub members: u32,
}

impl Votes {
    /// The share of members choosing `action`.
    pub fn share(&self, action: Action) -> f64 {
        let change = f64::from(self.lane_change) / f64::from(self.members.max(1));
        match action {
            Action::LaneChange => change,
            Action::LaneKeep => 1.0 - change,
        }
    }
}

impl Ensemble {
    /// The same members beside another `model` of the same shape (the serving cache's copy
    /// of the same model with a shared prior).
    pub fn with_model(&self, model: Model) -> Self {
        Self {
            model,
            width: self.width,
            params: self.params.clone(),
        }
    }

    /// An ensemble of `model` with members' personal models of the same learner; every
    /// parameter finite, at least one member, at most [`MAX_MEMBERS`].
    pub fn new(model: Model, members: &[Model]) -> Result<Self, String> {
        let params: Vec<Vec<f32>> = members.iter().map(personal_params).collect();
        Self::from_params(model, params)
    }

    /// An ensemble from stored member parameters.
    pub fn from_params(model: Model, members: Vec<Vec<f32>>) -> Result<Self, String> {
        if matches!(model, Model::Ensemble(_)) {
            return Err("an ensemble of an ensemble is not a model".into());
        }
        if members.is_empty() || members.len() > MAX_MEMBERS {
            return Err(format!(
                "an ensemble needs 1 to {MAX_MEMBERS} members, got {}",
                members.len()
            ));
        }
        let width = personal(&model).parameters();
        if let Some(bad) = members
            .iter()
            .find(|m| m.len() != width || m.iter().any(|v| !v.is_finite()))
        {
            return Err(format!(
                "each member of a {} ensemble needs {width} finite parameters, got {}",
                model.learner(),
                bad.len()
            ));
        }
        Ok(Self {
            model,
            width,
            params: members.concat().into_boxed_slice(),
        })
    }

    /// Number of members.
    pub fn members(&self) -> usize {
        self.params.len() / self.width.max(1)
    }

    /// Each member's parameters.
    pub fn member_params(&self) -> impl Iterator<Item = &[f32]> {
        self.params.chunks_exact(self.width.max(1))
    }

    /// How the members vote for a normalised context. Each member's arm is the one its
    /// preference for `lane_change` picks, blended with the population's as the model is.
    pub fn votes_normalised(&self, x: &[f64; N_FEATURES]) -> Votes {
        let prior = match &self.model {
            Model::Blend(b) => Some((b.weight, b.population.preference_normalised(x))),
            _ => None,
        };
        let mut lane_change = 0;
        match personal(&self.model) {
            Model::Logistic(m) => {
                let row = m.basis().row(x);
                for member in self.member_params() {
                    let z = row.dot(member);
                    let change = match prior {
                        Some((weight, population)) => {
                            preferred(blend(weight, sigmoid(z), population)) == Action::LaneChange
                        }
                        None => z > 0.0,
                    };
                    lane_change += u32::from(change);
                }
            }
            Model::Paper(_) => {
                for member in self.member_params() {
                    let Some(policy) = paper_member(member) else {
                        continue;
                    };
                    let change = match prior {
                        Some((weight, population)) => {
                            let own = policy.preference_normalised(x);
                            preferred(blend(weight, own, population)) == Action::LaneChange
                        }
                        None => policy.decide_normalised(x) == Action::LaneChange,
                    };
                    lane_change += u32::from(change);
                }
            }
            Model::Blend(_) | Model::Ensemble(_) => {}
        }
        Votes {
            lane_change,
            members: self.members() as u32,
        }
    }
}

/// The model whose parameters members hold: a blend's personal model, else the model.
fn personal(model: &Model) -> &Model {
    match model {
        Model::Blend(b) => &b.personal,
        other => other,
    }
}

/// A member's parameters, narrowed to `f32`.
fn personal_params(member: &Model) -> Vec<f32> {
    let wide: Vec<f64> = match personal(member) {
        Model::Paper(p) => p.to_vec(),
        Model::Logistic(m) => m.weights().to_vec(),
        Model::Blend(_) | Model::Ensemble(_) => Vec::new(),
    };
    wide.into_iter().map(|v| v as f32).collect()
}

/// A paper member's network, widened back to `f64`.
fn paper_member(params: &[f32]) -> Option<Policy> {
    let mut wide = [0.0; Policy::PARAMS];
    if params.len() != Policy::PARAMS {
        return None;
    }
    for (w, p) in wide.iter_mut().zip(params) {
        *w = f64::from(*p);
    }
    Policy::from_slice(&wide)
}

/// The indices of a seeded bootstrap resample of `n` events: `min(n, MAX_RESAMPLE)` draws
/// with replacement.
pub fn bootstrap(n: usize, seed: u64) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n.min(MAX_RESAMPLE))
        .map(|_| rng.random_range(0..n))
        .collect()
}

#[cfg(test)]
mod tests;

//! Exploration strategies (`docs/exploration.md`): how a decision that asks to explore
//! (`explore: true`) picks its arm, and with what probability, which feedback carries into
//! the learners' importance weights.
//!
//! Every draw comes from the decision's nonce, which its id carries, so a decision can be
//! replayed from its id.

use serde::{Deserialize, Serialize};

use crate::domain::action::Action;
use crate::learn::ensemble::{MAX_MEMBERS, Votes};

/// What chose a decision's arm, as the API's `strategy` says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// The policy's own arm (`explore: false`, or exploration switched off).
    Greedy,
    /// A fair coin: the paper's logging policy, and `explore: true` before any model exists.
    Uniform,
    /// The policy's arm, except with probability ε a fair coin's.
    Epsilon,
    /// The arm of one member of the model's bootstrap ensemble, drawn at random, mixed with
    /// the coin so that no arm falls below the minimum propensity.
    Thompson,
}

impl Strategy {
    /// The name the API and settings give it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Greedy => "greedy",
            Self::Uniform => "uniform",
            Self::Epsilon => "epsilon",
            Self::Thompson => "thompson",
        }
    }

    /// The strategy of a code in a decision id.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Greedy),
            1 => Some(Self::Uniform),
            2 => Some(Self::Epsilon),
            3 => Some(Self::Thompson),
            _ => None,
        }
    }

    /// Its code in a decision id.
    pub fn code(self) -> u8 {
        match self {
            Self::Greedy => 0,
            Self::Uniform => 1,
            Self::Epsilon => 2,
            Self::Thompson => 3,
        }
    }
}

/// The deployment's exploration: `--exploration`, `--epsilon`, `--ensemble-size` and
/// `--min-propensity`, checked at start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exploration {
    strategy: Strategy,
    epsilon: f64,
    ensemble_size: u32,
    min_propensity: f64,
}

/// How a decision's arm was chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// The arm.
    pub action: Action,
    /// The probability with which the strategy chooses that arm in this context.
    pub propensity: f64,
    /// Whether the arm came from the strategy's random draw.
    pub explored: bool,
    /// The strategy that chose it.
    pub strategy: Strategy,
}

impl Choice {
    /// The policy's arm, chosen for certain.
    pub fn greedy(action: Action) -> Self {
        Self {
            action,
            propensity: 1.0,
            explored: false,
            strategy: Strategy::Greedy,
        }
    }
}

impl Exploration {
    /// The paper's: a fair coin.
    pub const UNIFORM: Self = Self {
        strategy: Strategy::Uniform,
        epsilon: 1.0,
        ensemble_size: 0,
        min_propensity: 0.5,
    };

    /// `--exploration NAME`: `thompson`, `epsilon` or `uniform`, with ε in (0, 1] (also the
    /// fallback of `thompson` for a model without an ensemble), 2 to 64 members, and a
    /// minimum propensity in (0, 0.5).
    pub fn new(
        name: &str,
        epsilon: f64,
        ensemble_size: u32,
        min_propensity: f64,
    ) -> Result<Self, String> {
        let strategy = match name {
            "thompson" => Strategy::Thompson,
            "uniform" => Strategy::Uniform,
            "epsilon" => Strategy::Epsilon,
            _ => {
                return Err(format!(
                    "unknown exploration {name:?} (expected thompson, epsilon or uniform)"
                ));
            }
        };
        if !(epsilon > 0.0 && epsilon <= 1.0) {
            return Err(format!(
                "--epsilon must be above 0 and at most 1, got {epsilon}"
            ));
        }
        if !(2..=MAX_MEMBERS as u32).contains(&ensemble_size) {
            return Err(format!(
                "--ensemble-size must be 2 to {MAX_MEMBERS}, got {ensemble_size}"
            ));
        }
        if !(min_propensity > 0.0 && min_propensity < 0.5) {
            return Err(format!(
                "--min-propensity must be above 0 and below 0.5, got {min_propensity}"
            ));
        }
        Ok(Self {
            strategy,
            epsilon,
            ensemble_size,
            min_propensity,
        })
    }

    /// The least propensity `thompson` gives either arm.
    pub fn min_propensity(&self) -> f64 {
        self.min_propensity
    }

    /// Members the worker trains beside each model: the ensemble size under `thompson`, 0
    /// (none) otherwise.
    pub fn ensemble_members(&self) -> u32 {
        match self.strategy {
            Strategy::Thompson => self.ensemble_size,
            _ => 0,
        }
    }

    /// The strategy `explore: true` asks for.
    pub fn strategy(&self) -> Strategy {
        self.strategy
    }

    /// ε (1 under `uniform`, where every exploring decision is the coin's).
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// The arm for a decision that asked to explore, from the policy's own arm (`None`
    /// without a model: then the coin), its ensemble's votes (`None` without one: then
    /// `thompson` falls back to `epsilon`) and the decision's random `draw`.
    pub fn choose(&self, greedy: Option<Action>, votes: Option<Votes>, draw: u64) -> Choice {
        let coin = if draw & 1 == 0 {
            Action::LaneChange
        } else {
            Action::LaneKeep
        };
        // The top 53 bits as a uniform number in [0, 1); the coin is the lowest bit.
        let u = (draw >> 11) as f64 / (1u64 << 53) as f64;
        let greedy = match (self.strategy, greedy, votes) {
            (Strategy::Thompson, Some(greedy), Some(votes)) if votes.members > 0 => {
                return self.thompson(greedy, votes, u);
            }
            (Strategy::Epsilon | Strategy::Thompson, Some(greedy), _) => greedy,
            _ => {
                return Choice {
                    action: coin,
                    propensity: 0.5,
                    explored: true,
                    strategy: Strategy::Uniform,
                };
            }
        };
        let explored = u < self.epsilon;
        let action = if explored { coin } else { greedy };
        let half = self.epsilon / 2.0;
        Choice {
            action,
            propensity: if action == greedy { 1.0 - half } else { half },
            explored,
            strategy: Strategy::Epsilon,
        }
    }

    /// Thompson sampling from the members' votes and a uniform number `u` in [0, 1): a
    /// member drawn at random picks `lane_change` with probability q, its share of the votes;
    /// mixed with the coin by the least weight λ that lifts the rarer arm to the minimum
    /// propensity, `lane_change` has probability (1 − λ)·q + λ/2, which is the propensity.
    /// It counts as explored when the arm is not the model's own.
    fn thompson(&self, greedy: Action, votes: Votes, u: f64) -> Choice {
        let q = votes.share(Action::LaneChange);
        let rarer = q.min(1.0 - q);
        let mix = if rarer >= self.min_propensity {
            0.0
        } else {
            (self.min_propensity - rarer) / (0.5 - rarer)
        };
        let change = (1.0 - mix) * q + mix / 2.0;
        let action = if u < change {
            Action::LaneChange
        } else {
            Action::LaneKeep
        };
        Choice {
            action,
            propensity: match action {
                Action::LaneChange => change,
                Action::LaneKeep => 1.0 - change,
            },
            explored: action != greedy,
            strategy: Strategy::Thompson,
        }
    }
}

#[cfg(test)]
mod tests;

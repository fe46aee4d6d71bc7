//! Exploration strategies (`docs/exploration.md`): how a decision that asks to explore
//! (`explore: true`) picks its arm, and with what probability, which feedback carries into
//! the learners' importance weights.
//!
//! Every draw comes from the decision's nonce, which its id carries, so a decision can be
//! replayed from its id.

use serde::{Deserialize, Serialize};

use crate::domain::action::Action;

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
}

impl Strategy {
    /// The name the API and settings give it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Greedy => "greedy",
            Self::Uniform => "uniform",
            Self::Epsilon => "epsilon",
        }
    }

    /// The strategy of a code in a decision id.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Greedy),
            1 => Some(Self::Uniform),
            2 => Some(Self::Epsilon),
            _ => None,
        }
    }

    /// Its code in a decision id.
    pub fn code(self) -> u8 {
        match self {
            Self::Greedy => 0,
            Self::Uniform => 1,
            Self::Epsilon => 2,
        }
    }
}

/// The deployment's exploration: `--exploration` and `--epsilon`, checked at start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exploration {
    strategy: Strategy,
    epsilon: f64,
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
    };

    /// `--exploration NAME --epsilon E`: `uniform` or `epsilon`, with ε in (0, 1].
    pub fn new(name: &str, epsilon: f64) -> Result<Self, String> {
        let strategy = match name {
            "uniform" => Strategy::Uniform,
            "epsilon" => Strategy::Epsilon,
            _ => {
                return Err(format!(
                    "unknown exploration {name:?} (expected epsilon or uniform)"
                ));
            }
        };
        if !(epsilon > 0.0 && epsilon <= 1.0) {
            return Err(format!(
                "--epsilon must be above 0 and at most 1, got {epsilon}"
            ));
        }
        Ok(Self { strategy, epsilon })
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
    /// without a model: then the coin) and the decision's random `draw`.
    pub fn choose(&self, greedy: Option<Action>, draw: u64) -> Choice {
        let coin = if draw & 1 == 0 {
            Action::LaneChange
        } else {
            Action::LaneKeep
        };
        let greedy = match (self.strategy, greedy) {
            (Strategy::Epsilon, Some(greedy)) => greedy,
            _ => {
                return Choice {
                    action: coin,
                    propensity: 0.5,
                    explored: true,
                    strategy: Strategy::Uniform,
                };
            }
        };
        // The top 53 bits as a uniform number in [0, 1); the coin is the lowest bit.
        let u = (draw >> 11) as f64 / (1u64 << 53) as f64;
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
}

#[cfg(test)]
mod tests {
    use super::*;

    fn draws(n: u64) -> impl Iterator<Item = u64> {
        // SplitMix64 of a counter: well spread, as a decision's mixed nonce is.
        (0..n).map(|i| {
            let mut z = i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        })
    }

    #[test]
    fn epsilon_takes_the_other_arm_at_half_epsilon_and_says_so_in_its_propensity() {
        let e = Exploration::new("epsilon", 0.2).unwrap();
        let n = 200_000;
        let mut other = 0;
        let mut explored = 0;
        for draw in draws(n) {
            let c = e.choose(Some(Action::LaneKeep), draw);
            assert_eq!(c.strategy, Strategy::Epsilon);
            if c.action == Action::LaneChange {
                other += 1;
                assert_eq!(c.propensity, 0.1);
                assert!(c.explored);
            } else {
                assert_eq!(c.propensity, 0.9);
            }
            explored += u64::from(c.explored);
        }
        let other = other as f64 / n as f64;
        let explored = explored as f64 / n as f64;
        assert!((other - 0.1).abs() < 0.005, "{other}");
        assert!((explored - 0.2).abs() < 0.005, "{explored}");
    }

    #[test]
    fn without_a_model_or_under_uniform_the_coin_decides() {
        for e in [
            Exploration::UNIFORM,
            Exploration::new("epsilon", 0.1).unwrap(),
        ] {
            let mut changes = 0;
            for draw in draws(10_000) {
                let greedy = (e.strategy() == Strategy::Uniform).then_some(Action::LaneKeep);
                let c = e.choose(greedy, draw);
                assert_eq!(
                    (c.strategy, c.propensity, c.explored),
                    (Strategy::Uniform, 0.5, true)
                );
                changes += u32::from(c.action == Action::LaneChange);
            }
            assert!((4_800..5_200).contains(&changes), "{changes}");
        }
    }

    #[test]
    fn settings_are_checked() {
        assert!(
            Exploration::new("thomson", 0.1)
                .unwrap_err()
                .contains("unknown")
        );
        assert!(
            Exploration::new("epsilon", 0.0)
                .unwrap_err()
                .contains("--epsilon")
        );
        assert!(Exploration::new("epsilon", 1.5).is_err());
        assert!(Exploration::new("epsilon", f64::NAN).is_err());
        assert!(Exploration::new("epsilon", 1.0).is_ok());
    }

    #[test]
    fn codes_round_trip() {
        for s in [Strategy::Greedy, Strategy::Uniform, Strategy::Epsilon] {
            assert_eq!(Strategy::from_code(s.code()), Some(s));
        }
        assert_eq!(Strategy::from_code(7), None);
    }
}

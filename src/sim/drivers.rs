//! Simulated fleet drivers: continuous contexts over the paper's ranges, uniformly random
//! actions (fleet-like logging, propensity 0.5), several families of rules, answer noise,
//! indecision near the boundary, answer bias, random answerers, and rules that change
//! part-way. Every parameter is fixed here, before anything is measured with it.

use rand::{Rng, RngExt};

use crate::domain::action::{Action, Reward};
use crate::domain::context::{Context, FEATURES};
use crate::learn::{Demonstration, Feedback};

/// What a driver wants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    /// Change lanes when the rear gap is above `rear_m`.
    RearThreshold {
        /// Rear gap needed, m.
        rear_m: f64,
    },
    /// Change lanes when the rear gap is above `rear_m` and the front gap below `front_m`.
    Conjunction {
        /// Rear gap needed, m.
        rear_m: f64,
        /// Largest front gap that bothers the driver, m.
        front_m: f64,
    },
    /// Change lanes when the time gap to the rear car (rear gap over its speed) is above
    /// `seconds`, and the car ahead is within `front_m`.
    TimeGap {
        /// Time gap needed, s.
        seconds: f64,
        /// Largest front gap that bothers the driver, m.
        front_m: f64,
    },
    /// Change lanes when a smooth utility of the normalised context is positive: a curved
    /// boundary with an interaction between the gaps.
    Utility {
        /// Weight of the rear gap.
        rear: f64,
        /// Weight of the front gap (a closer car ahead is more reason to change).
        front: f64,
        /// Weight of the rear gap × front gap interaction.
        interaction: f64,
        /// Weight of the rear car's speed (faster is less appealing).
        speed: f64,
        /// Constant.
        bias: f64,
    },
}

impl Rule {
    /// How far inside the lane-change region the context is, in normalised units (negative
    /// outside it); its sign is the rule.
    pub fn margin(&self, context: &Context) -> f64 {
        let [front, rear, speed] = context.values();
        let [nf, nr, ns] = context.normalised();
        let scale =
            |m: f64, feature: usize| m / (FEATURES[feature].level_hi - FEATURES[feature].level_lo);
        match *self {
            Rule::RearThreshold { rear_m } => scale(rear - rear_m, 1),
            Rule::Conjunction { rear_m, front_m } => {
                scale(rear - rear_m, 1).min(scale(front_m - front, 0))
            }
            Rule::TimeGap { seconds, front_m } => {
                let time_gap = if speed > 0.0 {
                    rear / (speed / 3.6)
                } else {
                    f64::INFINITY
                };
                ((time_gap - seconds) / 2.0).min(scale(front_m - front, 0))
            }
            Rule::Utility {
                rear,
                front,
                interaction,
                speed,
                bias,
            } => (rear * nr - front * nf + interaction * nr * nf - speed * ns + bias) / 4.0,
        }
    }

    /// The action the driver wants.
    pub fn wanted(&self, context: &Context) -> Action {
        if self.margin(context) > 0.0 {
            Action::LaneChange
        } else {
            Action::LaneKeep
        }
    }
}

/// How a driver answers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answers {
    /// Probability of a wrong answer anywhere.
    pub noise: f64,
    /// Within this margin of the boundary the answer is a coin toss.
    pub indecision: f64,
    /// Probability of "yes" whatever the car did (answer bias).
    pub yes_bias: f64,
    /// Every answer a coin toss.
    pub random: bool,
}

/// A simulated driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Driver {
    /// The rule.
    pub rule: Rule,
    /// The rule from event `change_at` on, if it changes.
    pub changed: Option<(usize, Rule)>,
    /// How it answers.
    pub answers: Answers,
}

impl Driver {
    /// The rule at the `event`th event.
    pub fn rule_at(&self, event: usize) -> Rule {
        match self.changed {
            Some((at, rule)) if event >= at => rule,
            _ => self.rule,
        }
    }

    /// The driver's answer to `action` in `context` at the `event`th event.
    pub fn answer<R: Rng + ?Sized>(
        &self,
        context: &Context,
        action: Action,
        event: usize,
        rng: &mut R,
    ) -> Reward {
        let a = self.answers;
        let agree = if a.random {
            rng.random_bool(0.5)
        } else if rng.random_bool(a.yes_bias) {
            true
        } else {
            let rule = self.rule_at(event);
            let honest = rule.wanted(context) == action;
            if rule.margin(context).abs() < a.indecision {
                rng.random_bool(0.5)
            } else if rng.random_bool(a.noise) {
                !honest
            } else {
                honest
            }
        };
        if agree {
            Reward::Agree
        } else {
            Reward::Disagree
        }
    }
}

/// A context drawn uniformly over the paper's level ranges (TABLE II).
pub fn random_context<R: Rng + ?Sized>(rng: &mut R) -> Context {
    let values =
        std::array::from_fn(|f| rng.random_range(FEATURES[f].level_lo..=FEATURES[f].level_hi));
    Context::new(values).unwrap_or_else(|_| unreachable!("the paper's ranges are accepted"))
}

/// `n` feedback events under fleet logging: random contexts, a fair coin for the action
/// (logged propensity 0.5), answered by the driver; ids `{prefix}-{i}` from `first`.
pub fn session<R: Rng + ?Sized>(
    driver: &Driver,
    prefix: &str,
    first: usize,
    n: usize,
    rng: &mut R,
) -> Vec<(String, Feedback)> {
    (first..first + n)
        .map(|event| {
            let context = random_context(rng);
            let action = if rng.random_bool(0.5) {
                Action::LaneChange
            } else {
                Action::LaneKeep
            };
            let reward = driver.answer(&context, action, event, rng);
            let feedback = Feedback {
                context,
                action,
                reward,
                propensity: Some(0.5),
            };
            (format!("{prefix}-{event}"), feedback)
        })
        .collect()
}

/// `n` demonstrations of `rule` at random contexts: the test set.
pub fn test_set<R: Rng + ?Sized>(rule: &Rule, n: usize, rng: &mut R) -> Vec<Demonstration> {
    (0..n)
        .map(|_| {
            let context = random_context(rng);
            Demonstration {
                context,
                action: rule.wanted(&context),
            }
        })
        .collect()
}

/// Consistent answers with a little noise and indecision, varied across drivers.
fn consistent(i: usize) -> Answers {
    Answers {
        noise: [0.0, 0.02, 0.04][i % 3],
        indecision: [0.02, 0.04, 0.06][i / 3 % 3],
        yes_bias: 0.0,
        random: false,
    }
}

/// The fleet: 12 drivers of each rule family (rear threshold, conjunction, time gap,
/// utility), their parameters spread over the paper's ranges.
pub fn fleet() -> Vec<Driver> {
    let mut drivers = Vec::new();
    for i in 0..12 {
        let t = i as f64 / 11.0;
        let rules = [
            Rule::RearThreshold {
                rear_m: 20.0 + 25.0 * t,
            },
            Rule::Conjunction {
                rear_m: 20.0 + 25.0 * t,
                front_m: 75.0 - 25.0 * ((i * 5 % 12) as f64 / 11.0),
            },
            Rule::TimeGap {
                seconds: 0.8 + 1.2 * t,
                front_m: 60.0 + 20.0 * ((i * 7 % 12) as f64 / 11.0),
            },
            Rule::Utility {
                rear: 3.0 + 2.0 * t,
                front: 2.0 + 2.0 * ((i * 5 % 12) as f64 / 11.0),
                interaction: if i % 2 == 0 { 3.0 } else { -3.0 },
                speed: 1.0,
                bias: -1.0 + 0.5 * t,
            },
        ];
        for rule in rules {
            drivers.push(Driver {
                rule,
                changed: None,
                answers: consistent(i),
            });
        }
    }
    drivers
}

/// Drivers who answer without a rule the gate can find: answer-biased ("yes" 55–85 % of the
/// time whatever the car did) and random answerers, `n` of each.
pub fn unreliable(n: usize) -> Vec<Driver> {
    (0..2 * n)
        .map(|i| Driver {
            rule: Rule::RearThreshold { rear_m: 30.0 },
            changed: None,
            answers: Answers {
                noise: 0.05,
                indecision: 0.04,
                yes_bias: if i < n {
                    0.55 + 0.3 * (i % 7) as f64 / 6.0
                } else {
                    0.0
                },
                random: i >= n,
            },
        })
        .collect()
}

/// The kinds of change in the drift protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// One threshold moves a little: the rear gap needed rises by 10 m.
    Shift,
    /// From conservative (a long rear gap, only a close car ahead) to assertive.
    Reversal,
    /// No change: the control, for how often a stable driver is taken for a changed one.
    None,
}

/// `n` drivers whose rule changes at event `at`.
pub fn drifting(change: Change, n: usize, at: usize) -> Vec<Driver> {
    (0..n)
        .map(|i| {
            let t = i as f64 / (n.max(2) - 1) as f64;
            let (old, new) = match change {
                Change::Shift | Change::None => {
                    let rear_m = 20.0 + 20.0 * t;
                    let front_m = 65.0 + 10.0 * t;
                    (
                        Rule::Conjunction { rear_m, front_m },
                        Rule::Conjunction {
                            rear_m: rear_m + 10.0,
                            front_m,
                        },
                    )
                }
                Change::Reversal => (
                    Rule::Conjunction {
                        rear_m: 42.0 + 8.0 * t,
                        front_m: 52.0 + 6.0 * t,
                    },
                    Rule::Conjunction {
                        rear_m: 15.0 + 8.0 * t,
                        front_m: 74.0 + 6.0 * t,
                    },
                ),
            };
            Driver {
                rule: old,
                changed: (change != Change::None).then_some((at, new)),
                answers: consistent(i),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests;

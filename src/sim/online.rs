//! `tactician reproduce --protocol online`: learning on the road. Simulated users of mixed
//! kinds get one decision a round through the decision path's own `choose` (a strategy with
//! `explore: true`, or `greedy`: `explore: false` throughout), answer it by their rule and
//! noise, and are retrained every 10 events as the worker would (gate, then selection,
//! publish on a pass), for 300 rounds per strategy. Reported: how often users agreed with what they were served, over all rounds and
//! the last 100, the final greedy accuracy on fresh designations, and the gate's verdicts.
//!
//! Users have no population model here: before a user's first publish, `explore: true` is the
//! coin under every strategy.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::drivers::{Driver, fleet, random_context, test_set, unreliable};
use super::parallel_map;
use super::reproduce::derive;
use crate::learn::Feedback;
use crate::learn::consistency::consistency;
use crate::learn::evaluation::test_accuracy;
use crate::learn::gate::{GateSettings, Verdict, evaluate};
use crate::learn::model::Model;
use crate::learn::selection::{SelectionSettings, select};
use crate::serving::decide::{DecisionSettings, choose};
use crate::serving::envelope::Envelope;
use crate::serving::exploration::Exploration;

/// Rounds (decisions, answers) per user.
pub const ROUNDS: usize = 300;
/// The last rounds reported apart, once the models have settled.
const LAST: usize = 100;
/// Events between retrains.
const RETRAIN_EVERY: usize = 10;
/// Consistent users (spread over the fleet's rule families), and unreliable ones of each kind.
const CONSISTENT: usize = 12;
const UNRELIABLE_EACH: usize = 2;

/// The simulated users: 12 consistent drivers over the four rule families, 2 answer-biased
/// and 2 random answerers.
fn users() -> Vec<(&'static str, Driver)> {
    let drivers = fleet();
    let step = drivers.len() / CONSISTENT;
    let mut users: Vec<(&'static str, Driver)> = (0..CONSISTENT)
        .map(|i| ("consistent", drivers[i * step + i % step]))
        .collect();
    for (i, d) in unreliable(UNRELIABLE_EACH).into_iter().enumerate() {
        users.push((
            if i < UNRELIABLE_EACH {
                "biased"
            } else {
                "random"
            },
            d,
        ));
    }
    users
}

/// One strategy's run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StrategyRow {
    /// `--exploration` and `--epsilon` as given.
    pub strategy: String,
    /// Share of all rounds whose served arm the user agreed with (consistent users).
    pub agreement: f64,
    /// The same over the last 100 rounds (all of them in a run of fewer).
    pub agreement_last_100: f64,
    /// Greedy accuracy of the last published model on 200 fresh designations (consistent
    /// users; 0 for a user never published).
    pub final_accuracy: f64,
    /// Share of each kind of user whose last verdict passed.
    pub passed: Vec<(String, f64)>,
}

/// The online protocol's report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OnlineReport {
    /// The seed.
    pub seed: u64,
    /// Rounds per user.
    pub rounds: usize,
    /// One row per strategy.
    pub strategies: Vec<StrategyRow>,
}

/// What one user's run ends with.
struct UserRun {
    agreed: Vec<bool>,
    accuracy: f64,
    passed: bool,
}

fn follow(
    driver: &Driver,
    seed: u64,
    rounds: usize,
    settings: &SelectionSettings,
    decisions: &DecisionSettings,
    explore: bool,
) -> UserRun {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let gate = GateSettings::default();
    let mut events: Vec<(String, Feedback)> = Vec::with_capacity(rounds);
    let mut model: Option<Model> = None;
    let mut passed = false;
    let mut agreed = Vec::with_capacity(rounds);
    for round in 0..rounds {
        let context = random_context(&mut rng);
        let greedy = model.as_ref().map(|m| m.decide(&context));
        let (choice, _) = choose(decisions, &context, greedy, explore, rng.random());
        let reward = driver.answer(&context, choice.action, round, &mut rng);
        agreed.push(reward.value() > 0.0);
        events.push((
            format!("o-{round}"),
            Feedback {
                context,
                action: choice.action,
                reward,
                propensity: Some(choice.propensity),
            },
        ));
        if (round + 1) % RETRAIN_EVERY == 0 {
            let counts = consistency(events.iter().map(|(_, f)| f));
            let outcome = evaluate(events.len() as u64, counts, &gate, || {
                select(&events, settings, seed, None)
            });
            passed = outcome.verdict == Verdict::Passed;
            if let (true, Some(candidate)) = (passed, outcome.candidate) {
                model = Some(candidate.model);
            }
        }
    }
    let tests = test_set(&driver.rule_at(rounds), 200, &mut rng);
    let accuracy = model
        .as_ref()
        .and_then(|m| test_accuracy(m, &tests))
        .unwrap_or(0.0);
    UserRun {
        agreed,
        accuracy,
        passed,
    }
}

fn share(values: impl Iterator<Item = bool>) -> f64 {
    let (n, yes) = values.fold((0usize, 0usize), |(n, y), v| (n + 1, y + usize::from(v)));
    if n == 0 { 0.0 } else { yes as f64 / n as f64 }
}

/// Runs the online protocol for `rounds` rounds under each of `strategies` (`(name, ε)`).
pub fn run(
    seed: u64,
    rounds: usize,
    settings: &SelectionSettings,
    strategies: &[(&str, f64)],
) -> OnlineReport {
    let users = users();
    let rows = strategies
        .iter()
        .map(|&(name, epsilon)| {
            // `greedy` serves `explore: false` throughout: the model's arm, `lane_keep` before.
            let explore = name != "greedy";
            let exploration = if explore {
                Exploration::new(name, epsilon)
                    .unwrap_or_else(|e| unreachable!("the protocol's strategies are valid: {e}"))
            } else {
                Exploration::UNIFORM
            };
            let decisions = DecisionSettings {
                exploration,
                envelope: Envelope::OFF,
            };
            let indices: Vec<usize> = (0..users.len()).collect();
            let runs = parallel_map(&indices, |&i| {
                follow(
                    &users[i].1,
                    derive(seed, i, 30),
                    rounds,
                    settings,
                    &decisions,
                    explore,
                )
            });
            let consistent: Vec<&UserRun> = runs
                .iter()
                .zip(&users)
                .filter(|(_, (kind, _))| *kind == "consistent")
                .map(|(r, _)| r)
                .collect();
            let passed = ["consistent", "biased", "random"]
                .iter()
                .map(|kind| {
                    let of_kind = runs.iter().zip(&users).filter(|(_, (k, _))| k == kind);
                    (kind.to_string(), share(of_kind.map(|(r, _)| r.passed)))
                })
                .collect();
            StrategyRow {
                strategy: if name == "epsilon" {
                    format!("epsilon {epsilon}")
                } else {
                    name.to_string()
                },
                agreement: share(consistent.iter().flat_map(|r| r.agreed.iter().copied())),
                agreement_last_100: share(
                    consistent
                        .iter()
                        .flat_map(|r| r.agreed[rounds.saturating_sub(LAST)..].iter().copied()),
                ),
                final_accuracy: consistent.iter().map(|r| r.accuracy).sum::<f64>()
                    / consistent.len().max(1) as f64,
                passed,
            }
        })
        .collect();
    OnlineReport {
        seed,
        rounds,
        strategies: rows,
    }
}

/// The online report as a plain-text table.
pub fn render(report: &OnlineReport) -> String {
    use std::fmt::Write as _;
    let mut out = format!(
        "Tactician reproduce --protocol online: {CONSISTENT} consistent, {UNRELIABLE_EACH} \
         answer-biased and {UNRELIABLE_EACH} random users, {} rounds, seed {}\n\n",
        report.rounds, report.seed
    );
    let _ = writeln!(
        out,
        "{:<14} {:>10} {:>14} {:>15} {:>18} {:>14} {:>14}",
        "strategy",
        "agreement",
        "last 100",
        "final accuracy",
        "consistent passed",
        "biased passed",
        "random passed"
    );
    for row in &report.strategies {
        let passed = |kind: &str| {
            row.passed
                .iter()
                .find(|(k, _)| k == kind)
                .map_or(0.0, |(_, v)| *v)
        };
        let _ = writeln!(
            out,
            "{:<14} {:>10.3} {:>14.3} {:>15.3} {:>18.2} {:>14.2} {:>14.2}",
            row.strategy,
            row.agreement,
            row.agreement_last_100,
            row.final_accuracy,
            passed("consistent"),
            passed("biased"),
            passed("random")
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::hyperparams::Hyperparams;
    use crate::learn::learner::LearnerName;

    /// The additive learner alone: the protocol's loop at a cost a debug build can run.
    fn additive() -> SelectionSettings {
        SelectionSettings {
            learners: vec![LearnerName::Additive],
            ..crate::sim::fleet::defaults(Hyperparams::default().validate().unwrap())
        }
    }

    #[test]
    fn epsilon_is_agreed_with_more_than_the_coin() {
        let report = run(3, 80, &additive(), &[("uniform", 1.0), ("epsilon", 0.1)]);
        let [uniform, epsilon] = [&report.strategies[0], &report.strategies[1]];
        assert!((uniform.agreement - 0.5).abs() < 0.06, "{uniform:?}");
        assert!(epsilon.agreement > uniform.agreement + 0.1, "{epsilon:?}");
        assert!(epsilon.final_accuracy > 0.7, "{epsilon:?}");
    }

    #[test]
    fn a_user_run_repeats_bit_for_bit_and_users_are_of_every_kind() {
        let users = users();
        assert_eq!(users.len(), CONSISTENT + 2 * UNRELIABLE_EACH);
        let kinds: std::collections::HashSet<_> = users.iter().map(|(k, _)| *k).collect();
        assert_eq!(kinds.len(), 3);
        let decisions = DecisionSettings {
            exploration: Exploration::new("epsilon", 0.2).unwrap(),
            envelope: Envelope::OFF,
        };
        let once = follow(&users[1].1, 5, 60, &additive(), &decisions, true);
        let again = follow(&users[1].1, 5, 60, &additive(), &decisions, true);
        assert_eq!(once.agreed, again.agreed);
        assert_eq!(once.accuracy.to_bits(), again.accuracy.to_bits());
        assert_eq!(once.passed, again.passed);
    }
}

//! `tactician reproduce --protocol online`: learning on the road. Simulated users of mixed
//! kinds get one decision a round through the decision path's own `choose` (a strategy with
//! `explore: true`, or `greedy`: `explore: false` throughout), answer it by their rule and
//! noise, and are retrained every 10 events as the worker would (gate, then selection,
//! publish on a pass), for 300 rounds per strategy. Reported: how often users agreed with what
//! they were served, over all rounds and the last 100, the final greedy accuracy on fresh
//! designations, and the gate's verdicts; with a safety envelope, how many decisions fell
//! inside it and how many lane changes were served there (none may be).
//!
//! The users share a population model, trained every 50 rounds on the pooled events of those
//! who pass gate steps 1–2, as the worker does: it serves a user until their own model is
//! published, and is the prior of their personal models.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::drivers::{Driver, fleet, random_context, test_set, unreliable};
use super::parallel_map;
use super::reproduce::derive;
use crate::domain::action::Action;
use crate::learn::Feedback;
use crate::learn::answer_bias::AnswerCheck;
use crate::learn::consistency::consistency;
use crate::learn::evaluation::test_accuracy;
use crate::learn::gate::{GateSettings, Verdict, evaluate, judge_candidate};
use crate::learn::model::Model;
use crate::learn::selection::{Prior, SelectionSettings, select};
use crate::serving::decide::{DecisionSettings, choose};
use crate::serving::envelope::Envelope;
use crate::serving::exploration::Exploration;

/// Rounds (decisions, answers) per user.
pub const ROUNDS: usize = 300;
/// The last rounds reported apart, once the models have settled.
const LAST: usize = 100;
/// The service's default `--ensemble-size` and `--min-propensity`.
const ENSEMBLE_SIZE: u32 = 8;
const MIN_PROPENSITY: f64 = 0.05;
/// Rounds per block of `agreement_by_50_rounds`.
const WINDOW: usize = 50;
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
    /// The same in each block of 50 rounds: how the annoyance falls as the models learn.
    pub agreement_by_50_rounds: Vec<f64>,
    /// Greedy accuracy of the last published model on 200 fresh designations (consistent
    /// users; 0 for a user never published).
    pub final_accuracy: f64,
    /// Share of each kind of user whose last verdict passed.
    pub passed: Vec<(String, f64)>,
    /// Share of all users' decisions whose context was inside the envelope.
    pub constrained: f64,
    /// Lane changes served inside the envelope, by a check written apart from the
    /// envelope's own: the figure that must be 0.
    pub envelope_violations: usize,
}

/// The online protocol's report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OnlineReport {
    /// The seed.
    pub seed: u64,
    /// Rounds per user.
    pub rounds: usize,
    /// The envelope the decisions kept to.
    pub limits: Limits,
    /// One row per strategy.
    pub strategies: Vec<StrategyRow>,
}

/// One user part-way: their events, published model and answers so far.
#[derive(Clone)]
struct UserState {
    rng: ChaCha8Rng,
    events: Vec<(String, Feedback)>,
    model: Option<Model>,
    passed: bool,
    /// The last gate run passed steps 1–2: the user's events join the population's pool.
    consistent: bool,
    agreed: Vec<bool>,
    /// Decisions inside the envelope, and lane changes served there.
    constrained: usize,
    violations: usize,
}

impl UserState {
    fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            events: Vec::new(),
            model: None,
            passed: false,
            consistent: false,
            agreed: Vec::new(),
            constrained: 0,
            violations: 0,
        }
    }
}

/// What serves the users and how they are trained.
struct Loop<'a> {
    settings: &'a SelectionSettings,
    decisions: DecisionSettings,
    explore: bool,
    /// What the violations are counted against (the envelope the decisions keep to).
    limits: Limits,
}

impl Loop<'_> {
    /// `RETRAIN_EVERY` rounds of one user, served by their model or else the population's,
    /// then the retrain, with the population as the prior.
    fn block(
        &self,
        driver: &Driver,
        seed: u64,
        user: &UserState,
        population: Option<&Prior>,
    ) -> UserState {
        let mut next = user.clone();
        let gate = GateSettings::default();
        for _ in 0..RETRAIN_EVERY {
            let round = next.events.len();
            let context = random_context(&mut next.rng);
            let serving = next.model.as_ref().or(population.map(|p| &p.model));
            let x = context.normalised();
            let greedy = serving.map(|m| m.decide_normalised(&x));
            let votes = serving.and_then(|m| m.votes_normalised(&x));
            let draw = next.rng.random();
            let (choice, _) = choose(&self.decisions, &context, greedy, votes, self.explore, draw);
            if self.limits.crossed_by(&context) {
                next.constrained += 1;
                next.violations += usize::from(choice.action == Action::LaneChange);
            }
            let reward = driver.answer(&context, choice.action, round, &mut next.rng);
            next.agreed.push(reward.value() > 0.0);
            next.events.push((
                format!("o-{round}"),
                Feedback {
                    context,
                    action: choice.action,
                    reward,
                    propensity: Some(choice.propensity),
                },
            ));
        }
        let counts = consistency(next.events.iter().map(|(_, f)| f));
        let answers = AnswerCheck::of(next.events.iter().map(|(_, f)| f));
        let outcome = evaluate(next.events.len() as u64, counts, answers, &gate, || {
            select(&next.events, self.settings, seed, population)
        });
        next.passed = outcome.verdict == Verdict::Passed;
        next.consistent = outcome.consistent;
        if let (true, Some(candidate)) = (next.passed, outcome.candidate) {
            next.model = Some(candidate.model);
        }
        next
    }

    /// The population model on the pooled events of the users who passed steps 1–2, when at
    /// least two did and it passes step 3, as the worker trains it.
    fn population(&self, states: &[UserState], seed: u64, version: i64) -> Option<Prior> {
        if states.iter().filter(|s| s.consistent).count() < 2 {
            return None;
        }
        let pool: Vec<(String, Feedback)> = states
            .iter()
            .enumerate()
            .filter(|(_, s)| s.consistent)
            .flat_map(|(u, s)| {
                s.events
                    .iter()
                    .map(move |(id, f)| (format!("{u}-{id}"), *f))
            })
            .collect();
        let (verdict, _, candidate) = judge_candidate(
            select(&pool, self.settings, seed, None),
            &GateSettings::default(),
        );
        (verdict == Verdict::Passed)
            .then_some(candidate)
            .flatten()
            .map(|c| Prior {
                model: c.model,
                version,
            })
    }
}

/// Rounds between population retrains.
const POPULATION_EVERY: usize = 50;

/// Every user through `rounds` rounds; returns their final states and the last population.
fn follow_all(
    users: &[(&'static str, Driver)],
    seed: u64,
    rounds: usize,
    run: &Loop<'_>,
) -> (Vec<UserState>, Option<Prior>) {
    let mut states: Vec<UserState> = (0..users.len())
        .map(|i| UserState::new(derive(seed, i, 30)))
        .collect();
    let mut population: Option<Prior> = None;
    let indices: Vec<usize> = (0..users.len()).collect();
    for block in 0..rounds / RETRAIN_EVERY {
        states = parallel_map(&indices, |&i| {
            run.block(
                &users[i].1,
                derive(seed, i, 31),
                &states[i],
                population.as_ref(),
            )
        });
        if ((block + 1) * RETRAIN_EVERY).is_multiple_of(POPULATION_EVERY) {
            let version = population.as_ref().map_or(1, |p| p.version + 1);
            if let Some(p) = run.population(&states, derive(seed, block, 32), version) {
                population = Some(p);
            }
        }
    }
    (states, population)
}

/// What one user's run ends with.
struct UserRun {
    agreed: Vec<bool>,
    accuracy: f64,
    passed: bool,
}

fn share(values: impl Iterator<Item = bool>) -> f64 {
    let (n, yes) = values.fold((0usize, 0usize), |(n, y), v| (n + 1, y + usize::from(v)));
    if n == 0 { 0.0 } else { yes as f64 / n as f64 }
}

/// Runs the online protocol for `rounds` rounds under each of `strategies` (`(name, ε)`),
/// every decision kept out of the envelope of `limits`.
pub fn run(
    seed: u64,
    rounds: usize,
    settings: &SelectionSettings,
    strategies: &[(&str, f64)],
    limits: Limits,
) -> Result<OnlineReport, String> {
    let envelope = Envelope::new(limits.min_rear_gap_m, limits.min_rear_time_gap_s)?;
    let users = users();
    let rows = strategies
        .iter()
        .map(|&(name, epsilon)| {
            // `greedy` serves `explore: false` throughout: the model's arm, `lane_keep` before.
            let explore = name != "greedy";
            let exploration = if explore {
                Exploration::new(name, epsilon, ENSEMBLE_SIZE, MIN_PROPENSITY)
                    .unwrap_or_else(|e| unreachable!("the protocol's strategies are valid: {e}"))
            } else {
                Exploration::UNIFORM
            };
            let decisions = DecisionSettings {
                exploration,
                envelope,
            };
            let settings = SelectionSettings {
                ensemble_members: exploration.ensemble_members(),
                ..settings.clone()
            };
            let run = Loop {
                settings: &settings,
                decisions,
                explore,
                limits,
            };
            let (states, population) = follow_all(&users, seed, rounds, &run);
            let runs: Vec<UserRun> = states
                .iter()
                .zip(&users)
                .enumerate()
                .map(|(i, (state, (_, driver)))| {
                    let mut rng = ChaCha8Rng::seed_from_u64(derive(seed, i, 33));
                    let tests = test_set(&driver.rule_at(rounds), 200, &mut rng);
                    let serving = state
                        .model
                        .as_ref()
                        .or(population.as_ref().map(|p| &p.model));
                    UserRun {
                        agreed: state.agreed.clone(),
                        accuracy: serving
                            .and_then(|m| test_accuracy(m, &tests))
                            .unwrap_or(0.0),
                        passed: state.passed,
                    }
                })
                .collect();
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
                agreement_by_50_rounds: (0..rounds.div_ceil(WINDOW))
                    .map(|w| {
                        share(consistent.iter().flat_map(|r| {
                            let end = ((w + 1) * WINDOW).min(r.agreed.len());
                            r.agreed[(w * WINDOW).min(end)..end].iter().copied()
                        }))
                    })
                    .collect(),
                final_accuracy: consistent.iter().map(|r| r.accuracy).sum::<f64>()
                    / consistent.len().max(1) as f64,
                passed,
                constrained: states.iter().map(|s| s.constrained).sum::<usize>() as f64
                    / states.iter().map(|s| s.events.len()).sum::<usize>().max(1) as f64,
                envelope_violations: states.iter().map(|s| s.violations).sum(),
            }
        })
        .collect();
    Ok(OnlineReport {
        seed,
        rounds,
        limits,
        strategies: rows,
    })
}

mod limits;
mod render;
pub use limits::Limits;
pub use render::render;

#[cfg(test)]
mod tests;

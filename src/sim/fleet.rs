//! `tactician reproduce --protocol fleet`: learners on fleet-like logging, and the gate on
//! perfectly consistent, answer-biased and random users (`docs/learning.md`, "Beyond the
//! paper").
//!
//! Each driver of [`fleet`] gives 180 events (random contexts, a fair coin for the action);
//! each learner and the default selection are trained on the first 20, 50 and 180 and
//! judged on 200 fresh contexts of the driver's rule: customized (the driver's own model),
//! non-customized (the other drivers' models), and served (the model the gate lets serve:
//! the driver's own when it passes, else the population model). The population model of a
//! driver is trained on the other half of the fleet, never on the driver.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::drivers::{Answers, Driver, Rule, fleet, session, test_set, unreliable};
use super::parallel_map;
use super::reproduce::derive;
use crate::domain::action::Action;
use crate::domain::context::paper_grid;
use crate::learn::answer_bias::AnswerCheck;
use crate::learn::consistency::consistency;
use crate::learn::evaluation::test_accuracy;
use crate::learn::gate::{GateSettings, Verdict, evaluate};
use crate::learn::hyperparams::ValidHyperparams;
use crate::learn::learner::LearnerName;
use crate::learn::model::Model;
use crate::learn::selection::{Prior, SelectionMethod, SelectionSettings, select};
use crate::learn::{Demonstration, Feedback};

/// Event counts the learners are judged at.
pub const EVENT_COUNTS: [usize; 3] = [20, 50, 180];
/// Fresh contexts in each driver's test set.
const TEST_CONTEXTS: usize = 200;
/// Perfectly consistent single-threshold users in the gate study.
const THRESHOLD_USERS: usize = 2000;
/// Answer-biased users, and random answerers, in the gate study.
const UNRELIABLE_USERS: usize = 100;

/// The configurations compared: each learner alone, and the default selection.
pub fn configurations(hyperparams: ValidHyperparams) -> Vec<(&'static str, SelectionSettings)> {
    let alone = |learner| SelectionSettings {
        learners: vec![learner],
        method: SelectionMethod::Cv,
        folds: 5,
        validation_fraction: 0.2,
        hyperparams,
        population_prior: false,
        ensemble_members: 0,
    };
    vec![
        ("paper", SelectionSettings::paper(hyperparams, 0.2)),
        ("additive", alone(LearnerName::Additive)),
        ("grid", alone(LearnerName::Grid)),
        ("selection", defaults(hyperparams)),
    ]
}

/// The service's default selection settings.
pub fn defaults(hyperparams: ValidHyperparams) -> SelectionSettings {
    SelectionSettings {
        learners: LearnerName::ALL.to_vec(),
        method: SelectionMethod::Cv,
        folds: 5,
        validation_fraction: 0.2,
        hyperparams,
        population_prior: true,
        ensemble_members: 0,
    }
}

/// One configuration's accuracies at one event count (means over the fleet).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Accuracies {
    /// Configuration name.
    pub learner: String,
    /// The driver's own model on the driver's test set.
    pub customized: f64,
    /// The other drivers' models on the driver's test set.
    pub non_customized: f64,
    /// The model the gate lets serve (the population model where the gate does not pass).
    pub served: f64,
    /// Share of drivers whose gate passed.
    pub passed: f64,
}

/// The accuracies at one event count.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AtEvents {
    /// Events trained on.
    pub events: usize,
    /// The population model (trained without the driver) on the driver's test set.
    pub population: f64,
    /// Each configuration.
    pub learners: Vec<Accuracies>,
}

/// The gate on users the paper's learner struggles with, and on unreliable ones.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateStudy {
    /// Perfectly consistent users whose rule is one rear-gap threshold, on the paper's grid.
    pub threshold_users: usize,
    /// Of those, gated under the paper's method.
    pub gated_paper: usize,
    /// Of those, gated under the default settings.
    pub gated_defaults: usize,
    /// Answer-biased users (fleet logging, 180 events).
    pub biased_users: usize,
    /// Share of them the default gate rejects.
    pub biased_rejected: f64,
    /// Random answerers.
    pub random_users: usize,
    /// Share of them the default gate rejects.
    pub random_rejected: f64,
}

/// The fleet protocol's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FleetReport {
    /// Seed.
    pub seed: u64,
    /// Drivers in the fleet.
    pub drivers: usize,
    /// By event count.
    pub accuracy: Vec<AtEvents>,
    /// The gate study.
    pub gate: GateStudy,
}

/// A driver's 180 events and test set.
type DriverData = (Vec<(String, Feedback)>, Vec<Demonstration>);

struct Trained {
    model: Option<Model>,
    passed: bool,
}

fn train(
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
    seed: u64,
    prior: Option<&Prior>,
) -> Trained {
    let counts = consistency(events.iter().map(|(_, f)| f));
    let outcome = evaluate(
        events.len() as u64,
        counts,
        AnswerCheck::of(events.iter().map(|(_, f)| f)),
        &GateSettings::default(),
        || select(events, settings, seed, prior),
    );
    let passed = outcome.verdict == Verdict::Passed;
    let model = match outcome.candidate {
        Some(c) => Some(c.model),
        // Judge a driver the gate held back by what the learner makes of its events anyway.
        None => select(events, settings, seed, prior).ok().map(|f| f.model),
    };
    Trained { model, passed }
}

/// Runs the fleet protocol.
pub fn run(seed: u64, hyperparams: ValidHyperparams) -> FleetReport {
    let drivers = fleet();
    let data: Vec<DriverData> = drivers
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let mut rng = ChaCha8Rng::seed_from_u64(derive(seed, i, 10));
            let events = session(d, &format!("d{i}"), 0, 180, &mut rng);
            (events, test_set(&d.rule, TEST_CONTEXTS, &mut rng))
        })
        .collect();
    // A population model for each half of the fleet, trained on the other half.
    let populations: Vec<Option<Prior>> = parallel_map(&[0usize, 1], |&half| {
        let pooled: Vec<(String, Feedback)> = data
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 2 != half)
            .flat_map(|(_, (events, _))| events.iter().cloned())
            .collect();
        select(
            &pooled,
            &defaults(hyperparams),
            derive(seed, half, 11),
            None,
        )
        .ok()
        .map(|f| Prior {
            model: f.model,
            version: half as i64 + 1,
        })
    });
    let accuracy = EVENT_COUNTS
        .iter()
        .map(|&n| at_events(n, &data, &populations, seed, hyperparams))
        .collect();
    FleetReport {
        seed,
        drivers: drivers.len(),
        accuracy,
        gate: gate_study(seed, hyperparams),
    }
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

fn at_events(
    n: usize,
    data: &[DriverData],
    populations: &[Option<Prior>],
    seed: u64,
    hyperparams: ValidHyperparams,
) -> AtEvents {
    let prior_of = |i: usize| populations[i % 2].as_ref();
    let population_model = |i: usize| prior_of(i).map(|p| &p.model);
    let accuracy_of = |model: Option<&Model>, tests: &[Demonstration]| {
        model.and_then(|m| test_accuracy(m, tests)).unwrap_or(0.0)
    };
    let population = mean(
        data.iter()
            .enumerate()
            .map(|(i, (_, t))| accuracy_of(population_model(i), t)),
    );
    let learners =
        configurations(hyperparams)
            .into_iter()
            .map(|(name, settings)| {
                let indices: Vec<usize> = (0..data.len()).collect();
                let trained: Vec<Trained> = parallel_map(&indices, |&i| {
                    let prior = settings.population_prior.then(|| prior_of(i)).flatten();
                    train(&data[i].0[..n], &settings, derive(seed, i, 12), prior)
                });
                let customized = mean(
                    trained
                        .iter()
                        .zip(data)
                        .map(|(t, (_, tests))| accuracy_of(t.model.as_ref(), tests)),
                );
                let non_customized = mean(data.iter().enumerate().flat_map(|(i, (_, tests))| {
                    trained
                        .iter()
                        .enumerate()
                        .filter(move |(j, _)| *j != i)
                        .map(|(_, t)| accuracy_of(t.model.as_ref(), tests))
                        .collect::<Vec<_>>()
                }));
                let served = mean(trained.iter().zip(data).enumerate().map(
                    |(i, (t, (_, tests)))| {
                        let model = if t.passed {
                            t.model.as_ref()
                        } else {
                            population_model(i)
                        };
                        accuracy_of(model, tests)
                    },
                ));
                Accuracies {
                    learner: name.to_string(),
                    customized,
                    non_customized,
                    served,
                    passed: mean(trained.iter().map(|t| f64::from(u8::from(t.passed)))),
                }
            })
            .collect();
    AtEvents {
        events: n,
        population,
        learners,
    }
}

/// Whether the gate rejects a driver (any verdict but passed).
fn gated(events: &[(String, Feedback)], settings: &SelectionSettings, seed: u64) -> bool {
    !train(events, settings, seed, None).passed
}

fn gate_study(seed: u64, hyperparams: ValidHyperparams) -> GateStudy {
    let perfect = Answers {
        noise: 0.0,
        indecision: 0.0,
        yes_bias: 0.0,
        random: false,
    };
    let users: Vec<usize> = (0..THRESHOLD_USERS).collect();
    let paper = SelectionSettings::paper(hyperparams, 0.2);
    let defaults = defaults(hyperparams);
    let verdicts: Vec<(bool, bool)> = parallel_map(&users, |&i| {
        // A rear-gap threshold between two of the paper's levels, on the paper's grid:
        // each context once with each action.
        let rear_m = 15.0 + 10.0 * (i % 5) as f64;
        let driver = Driver {
            rule: Rule::RearThreshold { rear_m },
            changed: None,
            answers: perfect,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(derive(seed, i, 13));
        let events: Vec<(String, Feedback)> = paper_grid()
            .iter()
            .flat_map(|c| Action::ALL.map(|a| (*c, a)))
            .enumerate()
            .map(|(t, (context, action))| {
                let reward = driver.answer(&context, action, t, &mut rng);
                let f = Feedback {
                    context,
                    action,
                    reward,
                    propensity: None,
                };
                (format!("t{i}-{t}"), f)
            })
            .collect();
        let s = derive(seed, i, 14);
        (gated(&events, &paper, s), gated(&events, &defaults, s))
    });
    let others = unreliable(UNRELIABLE_USERS);
    let indices: Vec<usize> = (0..others.len()).collect();
    let rejected: Vec<bool> = parallel_map(&indices, |&i| {
        let mut rng = ChaCha8Rng::seed_from_u64(derive(seed, i, 15));
        let events = session(&others[i], &format!("u{i}"), 0, 180, &mut rng);
        gated(&events, &defaults, derive(seed, i, 16))
    });
    let share =
        |part: &[bool]| part.iter().filter(|r| **r).count() as f64 / part.len().max(1) as f64;
    GateStudy {
        threshold_users: THRESHOLD_USERS,
        gated_paper: verdicts.iter().filter(|v| v.0).count(),
        gated_defaults: verdicts.iter().filter(|v| v.1).count(),
        biased_users: UNRELIABLE_USERS,
        biased_rejected: share(&rejected[..UNRELIABLE_USERS]),
        random_users: UNRELIABLE_USERS,
        random_rejected: share(&rejected[UNRELIABLE_USERS..]),
    }
}

/// The fleet report as plain-text tables.
pub fn render(report: &FleetReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Tactician reproduce --protocol fleet: {} drivers, seed {}\n",
        report.drivers, report.seed
    );
    let _ = writeln!(
        out,
        "{:<8} {:<10} {:<11} {:<15} {:<8} {:<8}",
        "events", "learner", "customized", "non-customized", "served", "passed"
    );
    for at in &report.accuracy {
        for l in &at.learners {
            let _ = writeln!(
                out,
                "{:<8} {:<10} {:<11.3} {:<15.3} {:<8.3} {:<8.2}",
                at.events, l.learner, l.customized, l.non_customized, l.served, l.passed
            );
        }
        let _ = writeln!(
            out,
            "{:<8} {:<10} {:<11.3}\n",
            at.events, "population", at.population
        );
    }
    let g = &report.gate;
    let _ = writeln!(
        out,
        "gate: {} perfectly consistent rear-threshold users gated: {} under the paper's method, {} under the defaults",
        g.threshold_users, g.gated_paper, g.gated_defaults
    );
    let _ = writeln!(
        out,
        "gate: rejected {:.1} % of {} answer-biased and {:.1} % of {} random answerers",
        100.0 * g.biased_rejected,
        g.biased_users,
        100.0 * g.random_rejected,
        g.random_users
    );
    out
}

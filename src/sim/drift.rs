//! `tactician reproduce --protocol drift`: drivers whose rule changes after 180 events,
//! retrained every 10 events as the worker would (span choice, gate, selection, publish on
//! a pass), judged 30, 60 and 120 events after the change on 200 fresh contexts of the new
//! rule.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::drivers::{Change, drifting, session, test_set};
use super::parallel_map;
use super::reproduce::derive;
use crate::learn::answer_bias::AnswerCheck;
use crate::learn::consistency::consistency;
use crate::learn::evaluation::test_accuracy;
use crate::learn::gate::{GateSettings, Verdict, evaluate};
use crate::learn::learner::Fitted;
use crate::learn::selection::{SelectionSettings, select};
use crate::learn::span::{Published, SpanReason, choose_span};

/// Events of the old rule before the change.
pub const CHANGE_AT: usize = 180;
/// Events after the change the protocol reports at.
pub const AFTER: [usize; 3] = [30, 60, 120];
/// Events between retrains.
const RETRAIN_EVERY: usize = 10;
/// Drivers of each kind of change.
const DRIVERS: usize = 12;

/// One kind of change at one point after it (means over its drivers).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AfterChange {
    /// Events after the change.
    pub events: usize,
    /// The published model on the new rule.
    pub accuracy: f64,
    /// Share of drivers whose latest verdict passed.
    pub latest_passed: f64,
    /// Share of drivers whose published model was trained on a recent span.
    pub recent_span: f64,
}

/// One kind of change.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriftCase {
    /// `shift`, `reversal`, or `none` (the control: accuracy on the unchanged rule).
    pub change: String,
    /// By events after the change.
    pub after: Vec<AfterChange>,
}

/// The drift protocol's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriftReport {
    /// Seed.
    pub seed: u64,
    /// `--history-window` used.
    pub history_window: usize,
    /// Each kind of change.
    pub cases: Vec<DriftCase>,
}

/// What the protocol notes at one report point.
#[derive(Clone, Copy)]
struct Snapshot {
    accuracy: f64,
    passed: bool,
    recent: bool,
}

/// Runs the drift protocol with `settings` and `history_window`.
pub fn run(seed: u64, settings: &SelectionSettings, history_window: usize) -> DriftReport {
    let cases = [
        (Change::Shift, "shift"),
        (Change::Reversal, "reversal"),
        (Change::None, "none"),
    ]
    .into_iter()
    .enumerate()
    .map(|(k, (change, name))| {
        let drivers = drifting(change, DRIVERS, CHANGE_AT);
        let indices: Vec<usize> = (0..drivers.len()).collect();
        let snapshots: Vec<Vec<Snapshot>> = parallel_map(&indices, |&i| {
            follow(
                &drivers[i],
                derive(seed, 100 * k + i, 20),
                settings,
                history_window,
            )
        });
        let after = AFTER
            .iter()
            .enumerate()
            .map(|(p, &events)| {
                let at = |f: fn(&Snapshot) -> f64| {
                    snapshots.iter().map(|s| f(&s[p])).sum::<f64>() / snapshots.len() as f64
                };
                AfterChange {
                    events,
                    accuracy: at(|s| s.accuracy),
                    latest_passed: at(|s| f64::from(u8::from(s.passed))),
                    recent_span: at(|s| f64::from(u8::from(s.recent))),
                }
            })
            .collect();
        DriftCase {
            change: name.to_string(),
            after,
        }
    })
    .collect();
    DriftReport {
        seed,
        history_window,
        cases,
    }
}

/// One driver's whole run: its events arrive, it is retrained every 10, and it is noted at
/// each report point.
fn follow(
    driver: &super::drivers::Driver,
    seed: u64,
    settings: &SelectionSettings,
    history_window: usize,
) -> Vec<Snapshot> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let last = CHANGE_AT + AFTER[AFTER.len() - 1];
    let events = session(driver, "e", 0, last, &mut rng);
    let new_rule = driver.rule_at(CHANGE_AT);
    let tests = test_set(&new_rule, 200, &mut rng);
    let gate = GateSettings::default();
    let mut published: Option<Fitted> = None;
    let mut latest_span: Option<String> = None;
    let mut snapshots = Vec::new();
    for end in (RETRAIN_EVERY..=last).step_by(RETRAIN_EVERY) {
        let data = &events[..end];
        let view = published
            .as_ref()
            .map(|p| Published::of(&p.model, &p.report));
        let choice = choose_span(
            data,
            history_window,
            gate.min_consistency,
            gate.min_pairs,
            view,
            latest_span.as_deref(),
        );
        latest_span =
            (choice.reason != SpanReason::WholeHistory).then(|| data[choice.start].0.clone());
        let span = &data[choice.start..];
        let counts = consistency(span.iter().map(|(_, f)| f));
        let answers = AnswerCheck::of(span.iter().map(|(_, f)| f));
        let outcome = evaluate(span.len() as u64, counts, answers, &gate, || {
            select(span, settings, seed, None)
        });
        let passed = outcome.verdict == Verdict::Passed;
        if let (true, Some(mut candidate)) = (passed, outcome.candidate) {
            let times = vec![crate::domain::timestamp::Timestamp::from_unix_ms(0); data.len()];
            candidate.report.span = Some(choice.record(data, &times));
            published = Some(candidate);
        }
        if AFTER.iter().any(|a| CHANGE_AT + a == end) {
            snapshots.push(Snapshot {
                accuracy: published
                    .as_ref()
                    .and_then(|p| test_accuracy(&p.model, &tests))
                    .unwrap_or(0.0),
                passed,
                recent: published
                    .as_ref()
                    .and_then(|p| p.report.span.as_ref())
                    .is_some_and(|s| s.reason != SpanReason::WholeHistory),
            });
        }
    }
    snapshots
}

/// The drift report as a plain-text table.
pub fn render(report: &DriftReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Tactician reproduce --protocol drift: seed {}, history window {}, change after {CHANGE_AT} events\n",
        report.seed, report.history_window
    );
    let _ = writeln!(
        out,
        "{:<10} {:<7} {:<18} {:<14} {:<12}",
        "change", "after", "new-rule accuracy", "latest passed", "recent span"
    );
    for case in &report.cases {
        for a in &case.after {
            let _ = writeln!(
                out,
                "{:<10} {:<7} {:<18.3} {:<14.2} {:<12.2}",
                case.change, a.events, a.accuracy, a.latest_passed, a.recent_span
            );
        }
    }
    out
}

use std::sync::Arc;

use super::*;
use crate::domain::action::{Action, Reward};
use crate::domain::context::{Context, FEATURES};
use crate::learn::features::Basis;
use crate::learn::model::LogisticModel;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Events on the paper's grid answered by `rule` (true: wants a lane change), ids `e{i}`
/// from `first`.
fn events(
    n: usize,
    first: usize,
    seed: u64,
    mut rule: impl FnMut([f64; 3]) -> bool,
) -> Vec<(String, Feedback)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let values: [f64; 3] = std::array::from_fn(|f| {
                FEATURES[f].levels[rng.random_range(0..FEATURES[f].levels.len())]
            });
            let action = if rng.random_bool(0.5) {
                Action::LaneChange
            } else {
                Action::LaneKeep
            };
            let agree = (action == Action::LaneChange) == rule(values);
            let feedback = Feedback {
                context: Context::new(values).unwrap(),
                action,
                reward: if agree {
                    Reward::Agree
                } else {
                    Reward::Disagree
                },
                propensity: None,
            };
            (format!("e{}", first + i), feedback)
        })
        .collect()
}

/// A model that wants a lane change exactly when the rear gap is above `threshold` m.
fn rear_threshold(threshold: f64) -> Model {
    // Additive knots every 1/8 of the rear gap's 10–60 m: +1 above the threshold, −1 below.
    let weights = (0..Basis::Additive.len())
        .map(|i| {
            if (9..18).contains(&i) {
                let rear = 10.0 + (i - 9) as f64 * 50.0 / 8.0;
                if rear > threshold { 1.0 } else { -1.0 }
            } else {
                0.0
            }
        })
        .collect();
    Model::Logistic(Arc::new(
        LogisticModel::new(Basis::Additive, weights).unwrap(),
    ))
}

fn old(v: [f64; 3]) -> bool {
    v[1] > 30.0
}

fn reversed(v: [f64; 3]) -> bool {
    v[1] <= 30.0
}

#[test]
fn without_a_window_or_a_change_the_whole_history_is_used() {
    let history = events(300, 0, 1, old);
    let model = rear_threshold(30.0);
    let published = Published {
        model: &model,
        span_start: None,
    };
    let choice = choose_span(&history, 200, 0.6, 10, Some(published), None);
    assert_eq!((choice.start, choice.reason), (0, SpanReason::WholeHistory));
    let off = choose_span(&history, 0, 0.6, 10, Some(published), None);
    assert_eq!(off.start, 0);
}

#[test]
fn a_reversal_is_found_where_it_happened() {
    let mut history = events(180, 0, 2, old);
    history.extend(events(60, 180, 3, reversed));
    let model = rear_threshold(30.0);
    let published = Published {
        model: &model,
        span_start: None,
    };
    let choice = choose_span(&history, 200, 0.6, 10, Some(published), None);
    assert_eq!(choice.reason, SpanReason::Disagreement);
    assert!(
        (175..=190).contains(&choice.start),
        "start {}",
        choice.start
    );
    assert!(choice.span.ratio().unwrap() > choice.whole.ratio().unwrap());
}

#[test]
fn a_small_shift_of_one_threshold_is_found_once_enough_events_disagree() {
    let mut history = events(180, 0, 4, old);
    // The rear-gap threshold moves from 30 m to 45 m: only contexts at 40 m answer otherwise.
    history.extend(events(120, 180, 5, |v| v[1] > 45.0));
    let model = rear_threshold(30.0);
    let published = Published {
        model: &model,
        span_start: None,
    };
    let choice = choose_span(&history, 200, 0.6, 10, Some(published), None);
    assert_eq!(choice.reason, SpanReason::Disagreement, "{choice:?}");
    assert!(
        (150..=215).contains(&choice.start),
        "start {}",
        choice.start
    );
}

#[test]
fn a_published_recent_span_goes_on_capped_at_the_window() {
    let mut history = events(180, 0, 6, old);
    history.extend(events(250, 180, 7, reversed));
    let model = rear_threshold(31.0);
    let model = match model {
        // The model of the new rule: agree where the reversed rule wants a change.
        Model::Logistic(m) => Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Additive, m.weights().iter().map(|w| -w).collect()).unwrap(),
        )),
        other => other,
    };
    let published = Published {
        model: &model,
        span_start: Some("e180"),
    };
    let choice = choose_span(&history, 200, 0.6, 10, Some(published), None);
    assert_eq!(choice.reason, SpanReason::Continued);
    assert_eq!(choice.start, 430 - 200);
    let short = choose_span(&history[..300], 200, 0.6, 10, Some(published), None);
    assert_eq!((short.start, short.reason), (180, SpanReason::Continued));
}

#[test]
fn recent_consistent_events_after_inconsistent_ones_are_trained_on_alone() {
    // Random answers, then a consistent rule; no published model.
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut history = events(600, 0, 9, |_| rng.random_bool(0.5));
    history.extend(events(200, 600, 10, old));
    let choice = choose_span(&history, 200, 0.6, 10, None, None);
    assert_eq!(
        (choice.start, choice.reason),
        (600, SpanReason::RecentConsistent)
    );
    let record = choice.record(&history, &vec![Timestamp::from_unix_ms(0); history.len()]);
    assert_eq!(record.events, 200);
    assert_eq!(record.first_event_id.as_deref(), Some("e600"));
    assert!(record.consistency_ratio > record.whole_consistency_ratio);
}

#[test]
fn a_recent_span_not_yet_published_goes_on_while_the_old_model_still_disagrees() {
    let mut history = events(180, 0, 11, old);
    history.extend(events(40, 180, 12, reversed));
    let model = rear_threshold(30.0);
    let published = Published {
        model: &model,
        span_start: None,
    };
    // The latest verdict judged the span from e185 (collecting, say): it goes on.
    let choice = choose_span(&history, 200, 0.6, 10, Some(published), Some("e185"));
    assert_eq!((choice.start, choice.reason), (185, SpanReason::Continued));
}

#[test]
fn a_recorded_span_ends_where_its_events_ended_in_the_grown_log() {
    let trained = events(100, 0, 9, old);
    let mut grown = trained.clone();
    grown.extend(events(40, 100, 10, old));
    let times = vec![Timestamp::now(); trained.len()];
    let whole = choose_span(&trained, 0, 0.6, 10, None, None).record(&trained, &times);
    assert_eq!(whole.end_in(&grown), Some(100));
    let recent = SpanChoice {
        start: 70,
        ..choose_span(&trained, 0, 0.6, 10, None, None)
    }
    .record(&trained, &times);
    assert_eq!((recent.events, recent.end_in(&grown)), (30, Some(100)));
    // A log that no longer holds the span's first event, or is shorter than the span.
    assert_eq!(whole.end_in(&grown[1..]), None);
    assert_eq!(whole.end_in(&grown[..50]), None);
}

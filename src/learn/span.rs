//! Which of a user's events to train and gate on (`docs/learning.md`, "Changed tastes").
//!
//! A user whose preferences changed is not an inconsistent user: their recent events agree
//! with each other and disagree with the old ones. The whole history is used unless
//!
//! - the recent `window` events are consistent and the whole history is not
//!   (`recent_consistent`), or
//! - the published model gets the latest events wrong more often than its held-out accuracy
//!   allows (`disagreement`): the span starts where the excess of errors is most
//!   significant, or
//! - the published model was itself trained on a recent span (`continued`): its span goes
//!   on, capped at the window, so a retrain does not fall back to the old events.

use serde::{Deserialize, Serialize};

use super::Feedback;
use super::consistency::{Consistency, consistency};
use super::model::Model;
use crate::domain::timestamp::Timestamp;

/// Fewest events after a change point the disagreement test looks at.
const MIN_CHANGE_EVENTS: usize = 10;
/// The z-score of excess errors that counts as a change (one-sided, over every start in the
/// window; about 1 in 4 000 for one start).
const CHANGE_Z: f64 = 3.5;

/// Why a span was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SpanReason {
    /// The whole history.
    WholeHistory,
    /// The recent events are consistent and the whole history is not.
    RecentConsistent,
    /// The published model disagrees with the latest events beyond its held-out accuracy.
    Disagreement,
    /// The published model was trained on a recent span, which goes on.
    Continued,
}

/// The published model as the span choice sees it.
#[derive(Debug, Clone, Copy)]
pub struct Published<'a> {
    /// Its parameters.
    pub model: &'a Model,
    /// Its held-out (validation) accuracy.
    pub accuracy: f64,
    /// The first event of the recent span it was trained on; `None` for the whole history.
    pub span_start: Option<&'a str>,
}

/// The chosen span: `events[start..]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpanChoice {
    /// Index of its first event.
    pub start: usize,
    /// Why.
    pub reason: SpanReason,
    /// Consistency of the whole history.
    pub whole: Consistency,
    /// Consistency of the span.
    pub span: Consistency,
}

/// The span a verdict and a model record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TrainingSpan {
    /// Events in the span.
    pub events: u64,
    /// Id of its first event; a later retrain continues a recent span from it.
    pub first_event_id: Option<String>,
    /// When its first event happened.
    pub first_event_at: Option<Timestamp>,
    /// When its last event happened.
    pub last_event_at: Option<Timestamp>,
    /// Why this span.
    pub reason: SpanReason,
    /// Consistency ratio of the span (what the gate judged).
    pub consistency_ratio: Option<f64>,
    /// Consistency ratio of the whole history.
    pub whole_consistency_ratio: Option<f64>,
}

impl SpanChoice {
    /// The record of this choice over `events`, with each event's time.
    pub fn record(&self, events: &[(String, Feedback)], times: &[Timestamp]) -> TrainingSpan {
        TrainingSpan {
            events: events.len().saturating_sub(self.start) as u64,
            first_event_id: events.get(self.start).map(|(id, _)| id.clone()),
            first_event_at: times.get(self.start).copied(),
            last_event_at: times.last().copied(),
            reason: self.reason,
            consistency_ratio: self.span.ratio(),
            whole_consistency_ratio: self.whole.ratio(),
        }
    }
}

/// Chooses the span to train and gate on; `window` 0 always takes the whole history.
pub fn choose_span(
    events: &[(String, Feedback)],
    window: usize,
    min_consistency: f64,
    min_pairs: u64,
    published: Option<Published<'_>>,
) -> SpanChoice {
    let whole = consistency(events.iter().map(|(_, f)| f));
    let n = events.len();
    let whole_history = SpanChoice {
        start: 0,
        reason: SpanReason::WholeHistory,
        whole,
        span: whole,
    };
    if window == 0 {
        return whole_history;
    }
    let window_start = n.saturating_sub(window);
    let mut choice: Option<(usize, SpanReason)> = None;
    let mut consider = |start: usize, reason: SpanReason| {
        if choice.is_none_or(|(s, _)| start >= s) {
            choice = Some((start, reason));
        }
    };
    if n > window {
        let recent = consistency(events[window_start..].iter().map(|(_, f)| f));
        let consistent = |c: Consistency| c.ratio().is_some_and(|r| r >= min_consistency);
        if recent.pairs >= min_pairs && consistent(recent) && !consistent(whole) {
            consider(window_start, SpanReason::RecentConsistent);
        }
    }
    if let Some(p) = published {
        if let Some(start) = p
            .span_start
            .and_then(|id| events.iter().position(|(e, _)| e == id))
        {
            consider(start.max(window_start), SpanReason::Continued);
        }
        if let Some(start) = change_point(events, window_start, p) {
            consider(start, SpanReason::Disagreement);
        }
    }
    match choice {
        None => whole_history,
        Some((start, reason)) => SpanChoice {
            start,
            reason,
            whole,
            span: consistency(events[start..].iter().map(|(_, f)| f)),
        },
    }
}

/// The start, at or after `from`, after which the published model's errors exceed its
/// held-out error rate most significantly, if that excess counts as a change.
fn change_point(
    events: &[(String, Feedback)],
    from: usize,
    published: Published<'_>,
) -> Option<usize> {
    let n = events.len();
    if n < from + MIN_CHANGE_EVENTS {
        return None;
    }
    let error_rate = (1.0 - published.accuracy).clamp(0.02, 0.5);
    let wrong: Vec<bool> = events[from..]
        .iter()
        .map(|(_, f)| published.model.decide(&f.context) != f.implied_action())
        .collect();
    // Errors from each start to the end, walking back from the end.
    let mut errors_after = 0usize;
    let mut best: Option<(f64, usize)> = None;
    for (offset, &w) in wrong.iter().enumerate().rev() {
        errors_after += usize::from(w);
        let m = (wrong.len() - offset) as f64;
        if (m as usize) < MIN_CHANGE_EVENTS {
            continue;
        }
        let expected = m * error_rate;
        let z = (errors_after as f64 - expected) / (expected * (1.0 - error_rate)).sqrt();
        if best.is_none_or(|(b, _)| z > b) {
            best = Some((z, from + offset));
        }
    }
    best.filter(|(z, _)| *z >= CHANGE_Z).map(|(_, start)| start)
}

#[cfg(test)]
mod tests;

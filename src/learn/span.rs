//! Which of a user's events to train and gate on (`docs/learning.md`, "Changed tastes").
//!
//! A user whose preferences changed is not an inconsistent user: their recent events agree
//! with each other and disagree with the old ones. The whole history is used unless
//!
//! - the recent `window` events are consistent and the whole history is not
//!   (`recent_consistent`), or
//! - the published model gets the latest events wrong more often than the events before
//!   them (`disagreement`): the span starts where the excess of errors is most
//!   significant, or
//! - the published model, or the latest verdict, was on a recent span (`continued`): the
//!   span goes on, capped at the window, so a retrain does not fall back to the old events.

use serde::{Deserialize, Serialize};

use super::Feedback;
use super::consistency::{Consistency, consistency};
use super::model::Model;
use super::trainer::TrainingReport;
use crate::domain::timestamp::Timestamp;

/// Fewest events on each side of a change point the disagreement test looks at: a few
/// errors in a handful of events are noise, and a shorter span would not pass the gate.
const MIN_CHANGE_EVENTS: usize = 30;
/// The z-score of excess errors that counts as a change (one-sided; about 1 in 4 000 for
/// one start, and the window has up to 170).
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
    /// The first event of the recent span it was trained on; `None` for the whole history.
    pub span_start: Option<&'a str>,
}

impl<'a> Published<'a> {
    /// A published model and the report it was trained with.
    pub fn of(model: &'a Model, report: &'a TrainingReport) -> Self {
        Self {
            model,
            span_start: recent_start(report.span.as_ref()),
        }
    }
}

/// The first event of `span` when it is a recent one; `None` for the whole history.
pub fn recent_start(span: Option<&TrainingSpan>) -> Option<&str> {
    span.filter(|s| s.reason != SpanReason::WholeHistory)
        .and_then(|s| s.first_event_id.as_deref())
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

impl TrainingSpan {
    /// Where the events this span covered end in `events`, the same user's log now (it only
    /// grows while the user lives): the index after its last event. `None` when its first
    /// event is not there.
    pub fn end_in(&self, events: &[(String, Feedback)]) -> Option<usize> {
        let first = self.first_event_id.as_deref()?;
        let start = events.iter().position(|(id, _)| id == first)?;
        let end = start.saturating_add(usize::try_from(self.events).ok()?);
        (end <= events.len()).then_some(end)
    }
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
/// `previous` is the first event of the recent span the latest gate run judged, if it
/// judged one: that span goes on while no model trained on it is published yet, so the
/// disagreement of the old model cannot move its start on every retrain.
pub fn choose_span(
    events: &[(String, Feedback)],
    window: usize,
    min_consistency: f64,
    min_pairs: u64,
    published: Option<Published<'_>>,
    previous: Option<&str>,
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
    let find = |id: &str| events.iter().position(|(e, _)| e == id);
    let previous_start = previous.and_then(find);
    if let Some(start) = previous_start {
        consider(start.max(window_start), SpanReason::Continued);
    }
    if let Some(p) = published {
        let published_start = p.span_start.and_then(find);
        if let Some(start) = published_start {
            consider(start.max(window_start), SpanReason::Continued);
        }
        // Against a model older than the span being judged, a disagreement is the change
        // that span already follows.
        let current = previous_start.is_none() || previous_start == published_start;
        if current && let Some(start) = change_point(events, window_start, p) {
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

/// The start, at or after `from`, after which the published model's error rate exceeds its
/// error rate on the events before most significantly (a two-proportion z-test), if that
/// excess counts as a change. The model was trained on most events on both sides, so its
/// fit to the old events is the baseline; its held-out accuracy is not, since a model
/// retrained on a mix of old and new answers has already lost accuracy to the change.
fn change_point(
    events: &[(String, Feedback)],
    from: usize,
    published: Published<'_>,
) -> Option<usize> {
    let n = events.len();
    if n < MIN_CHANGE_EVENTS * 2 {
        return None;
    }
    let wrong: Vec<bool> = events
        .iter()
        .map(|(_, f)| published.model.decide(&f.context) != f.implied_action())
        .collect();
    let total_errors = wrong.iter().filter(|w| **w).count() as f64;
    let mut errors_after = 0.0;
    let mut best: Option<(f64, usize)> = None;
    for start in (from.max(MIN_CHANGE_EVENTS)..n).rev() {
        errors_after += f64::from(u8::from(wrong[start]));
        let after = (n - start) as f64;
        if after < MIN_CHANGE_EVENTS as f64 {
            continue;
        }
        let before = start as f64;
        let pooled = total_errors / n as f64;
        let spread = (pooled * (1.0 - pooled) * (1.0 / before + 1.0 / after)).sqrt();
        // With no error anywhere there is nothing to test.
        if spread == 0.0 {
            continue;
        }
        let z = (errors_after / after - (total_errors - errors_after) / before) / spread;
        if best.is_none_or(|(b, _)| z > b) {
            best = Some((z, start));
        }
    }
    best.filter(|(z, _)| *z >= CHANGE_Z).map(|(_, start)| start)
}

#[cfg(test)]
mod tests;

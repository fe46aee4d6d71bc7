//! `/ui/users/{user_id}`: one user. Status and the latest verdict with its reasons, the
//! history of gate runs as a chart over runs, the learning curve of the latest training (or
//! its candidates, for learners without a curve), the off-policy estimates, the versions,
//! and the recent feedback with how each decision was made.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::Response;
use maud::{Markup, html};

use super::{figure, ratio};
use crate::domain::ids::UserId;
use crate::http::models::{UserModel, user_model_view, version_view};
use crate::http::state::AppState;
use crate::learn::span::SpanReason;
use crate::serving::decision_id::DecisionClaims;
use crate::store::models::{GateRun, VERDICTS_KEPT};
use crate::ui::charts::{Marker, Point, Series, lines};
use crate::ui::layout::{PageError, Section, error_page, html_response, page};
use crate::ui::session::Viewer;

mod sections;

/// Recent feedback events shown.
pub const RECENT_FEEDBACK: u32 = 50;
/// Versions shown.
const VERSIONS: u32 = 50;

/// `GET /ui/users/{user_id}`; an unknown user is a `404` page.
pub async fn show(
    viewer: Viewer,
    State(state): State<AppState>,
    Path(segment): Path<String>,
) -> Result<Response, PageError> {
    let user = match UserId::parse_stored(&segment) {
        Ok(user) => user,
        Err(e) => {
            return Ok(error_page(
                StatusCode::UNPROCESSABLE_ENTITY,
                &e.detail,
                Some(&viewer),
            ));
        }
    };
    let Some(row) = state.store.user_model(&user).await? else {
        return Ok(error_page(
            StatusCode::NOT_FOUND,
            &format!("No data is stored for user {user}."),
            Some(&viewer),
        ));
    };
    let model = user_model_view(&state, &user, &row);
    let history = state
        .store
        .gate_history(&user, VERDICTS_KEPT as u32)
        .await?;
    let versions: Vec<_> = state
        .store
        .versions(&user, None, VERSIONS)
        .await?
        .iter()
        .map(|v| version_view(v, &row.demonstrations))
        .collect();
    let feedback = state.store.recent_feedback(&user, RECENT_FEEDBACK).await?;
    let decisions: Vec<_> = feedback
        .iter()
        .map(|f| {
            f.decision_id
                .as_deref()
                .and_then(|id| state.decider.key().read(&user, id).ok())
        })
        .collect();
    let body = html! {
        (summary(&model))
        (gate_history(&history, state.ui.min_validation_accuracy))
        (sections::training(&model))
        (sections::versions(&versions))
        (sections::feedback(&feedback, &decisions))
    };
    Ok(html_response(
        StatusCode::OK,
        page(&format!("User {user}"), Some(&viewer), Section::Users, body),
    ))
}

fn summary(m: &UserModel) -> Markup {
    html! {
        dl.figures {
            (figure("status", "Status", &format!("{:?}", m.status).to_lowercase()))
            (figure("policy-source", "Decisions come from", m.policy_source.as_str()))
            (figure("active-version", "Published version", &m.active_version.map_or("none".into(), |v| v.to_string())))
            (figure("feedback-events", "Feedback events", &m.feedback_events.to_string()))
            (figure("demonstrations", "Demonstrations", &m.demonstrations.to_string()))
            (figure("consistency-ratio", "Consistency ratio", &ratio(m.consistency_ratio)))
            (figure("accuracy-train", "Training accuracy", &ratio(m.accuracy.train)))
            (figure("accuracy-validation", "Validation accuracy", &ratio(m.accuracy.validation)))
            (figure("accuracy-test", "Test accuracy (demonstrations)", &ratio(m.accuracy.test)))
            (figure("learner", "Learner", &m.training.as_ref().map_or("none".into(), |t| t.learner.to_string())))
            (figure("pending-retrain", "Retrain waiting", if m.pending_retrain { "yes" } else { "no" }))
        }
        h2 { "Latest verdict" }
        @match (&m.gate.verdict, &m.gate.evaluated_at) {
            (Some(verdict), Some(at)) => {
                p {
                    strong data-figure="verdict" { (format!("{verdict:?}").to_lowercase()) }
                    " at " (at.to_rfc3339())
                }
                ol.reasons { @for reason in &m.gate.reasons { li { (reason) } } }
            }
            _ => { p { "The gate has not run for this user yet." } }
        }
    }
}

fn gate_history(runs: &[GateRun], min_accuracy: f64) -> Markup {
    let point = |r: &GateRun, y: f64, what: &str| Point {
        x: r.run as f64,
        y,
        title: format!(
            "run {} at {}: {} {y:.3} ({})",
            r.run,
            r.evaluated_at.to_rfc3339(),
            what,
            format!("{:?}", r.verdict).to_lowercase()
        ),
    };
    let series = [
        Series {
            name: "consistency".into(),
            colour: "#3d7fc4",
            points: runs
                .iter()
                .filter_map(|r| {
                    r.consistency_ratio
                        .map(|y| point(r, y, "consistency ratio"))
                })
                .collect(),
        },
        Series {
            name: "validation".into(),
            colour: "#e08a1e",
            points: runs
                .iter()
                .filter_map(|r| {
                    r.validation_accuracy
                        .map(|y| point(r, y, "candidate validation accuracy"))
                })
                .collect(),
        },
    ];
    let (first, last) = (
        runs.first().map_or(0.0, |r| r.run as f64),
        runs.last().map_or(1.0, |r| r.run as f64),
    );
    let ticks: Vec<(f64, String)> = runs
        .first()
        .into_iter()
        .chain(runs.last())
        .map(|r| (r.run as f64, format!("run {}", r.run)))
        .collect();
    let marker = Marker {
        at: min_accuracy,
        label: format!("min_validation_accuracy {min_accuracy}"),
    };
    html! {
        h2 { "Gate runs" }
        @if runs.is_empty() {
            p { "No gate run is recorded for this user." }
        } @else {
            p.note { "The last " (runs.len()) " gate runs (" (VERDICTS_KEPT) " are kept), those that trained nothing included." }
            section.chart {
                (lines("chart-history", "Consistency ratio and candidate validation accuracy per gate run",
                    &series, (first, last.max(first + 1.0)), &ticks, Some(&marker)))
                div.scroll {
                    table #history {
                        thead {
                            tr {
                                th.n { "run" } th { "when" } th { "verdict" } th { "step" } th.n { "events" }
                                th.n { "consistency" } th.n { "train" } th.n { "validation" } th.n { "version" } th { "span" }
                            }
                        }
                        tbody {
                            @for r in runs.iter().rev() {
                                tr {
                                    td.n { (r.run) }
                                    td { (r.evaluated_at.to_rfc3339()) }
                                    td { (format!("{:?}", r.verdict).to_lowercase()) @if r.published { " (published)" } }
                                    td { (r.step.as_str()) }
                                    td.n { (r.feedback_events) }
                                    td.n { (ratio(r.consistency_ratio)) }
                                    td.n { (ratio(r.train_accuracy)) }
                                    td.n { (ratio(r.validation_accuracy)) }
                                    td.n { (r.version.map_or("–".into(), |v| v.to_string())) }
                                    td { (r.span.as_ref().map_or("–".into(), |s| format!("{} events, {}", s.events, span_reason(s.reason)))) }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Why a gate run judged the span it did, in words.
fn span_reason(reason: SpanReason) -> &'static str {
    match reason {
        SpanReason::WholeHistory => "the whole history",
        SpanReason::RecentConsistent => "the recent events: consistent where the history is not",
        SpanReason::Disagreement => "the recent events: the model disagreed with them",
        SpanReason::Continued => "the recent span, continued",
    }
}

/// The share of `decided` (the recent feedback's decisions, where known) whose arm the
/// strategy's draw chose.
pub fn exploration_share(decided: &[Option<DecisionClaims>]) -> Option<f64> {
    let known: Vec<_> = decided.iter().flatten().collect();
    (!known.is_empty())
        .then(|| known.iter().filter(|c| c.explored).count() as f64 / known.len() as f64)
}

//! `/ui/`: the fleet at a glance. Users by status, the latest verdicts by the step that
//! settled them, the distributions of consistency ratios and of published models' accuracy
//! with the gate's thresholds marked, the population model, and this process's decisions
//! and feedback per minute.

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use maud::{Markup, html};

use super::{figure, percent, ratio, time_of_day};
use crate::domain::timestamp::Timestamp;
use crate::http::models::population_view;
use crate::http::state::AppState;
use crate::metrics::activity::Minute;
use crate::store::fleet::FleetSummary;
use crate::ui::charts::{Axis, Bar, Marker, bars};
use crate::ui::layout::{PageError, Section, html_response, page};
use crate::ui::session::Viewer;

/// Bins of the distributions: 0.05 wide.
pub const BINS: u32 = 20;

/// `GET /ui/`.
pub async fn show(viewer: Viewer, State(state): State<AppState>) -> Result<Response, PageError> {
    let fleet = state.store.fleet_summary(BINS).await?;
    let population = population_view(&state).await?;
    let now = Timestamp::unix_ms_now();
    let (decisions, feedback) = state.metrics.totals();
    let minutes = state.metrics.activity.minutes(now, decisions, feedback);
    let body = html! {
        (statuses(&fleet))
        (verdicts(&fleet))
        (distribution("consistency", "Consistency ratio at the latest gate run", &fleet.consistency,
            state.ui.min_consistency, "min_consistency"))
        (distribution("accuracy", "Validation accuracy of the published personal models", &fleet.accuracy,
            state.ui.min_validation_accuracy, "min_validation_accuracy"))
        h2 { "Population model" }
        dl.figures {
            (figure("population-status", "Status", &format!("{:?}", population.status).to_lowercase()))
            (figure("population-version", "Published version",
                &population.active_version.map_or("none".into(), |v| v.to_string())))
            (figure("population-contributors", "Contributing users", &population.contributors.len().to_string()))
            (figure("population-events", "Events in its sample", &population.feedback_events.to_string()))
            (figure("population-validation", "Validation accuracy", &ratio(population.accuracy.validation)))
            (figure("population-learner", "Learner",
                &population.training.as_ref().map_or("none".into(), |t| t.learner.to_string())))
            (figure("population-trained", "Trained at",
                &population.trained_at.map_or("never".into(), |t| t.to_rfc3339())))
        }
        (activity(&minutes, decisions, feedback, state.ui.started_ms))
    };
    Ok(html_response(
        StatusCode::OK,
        page("Fleet", Some(&viewer), Section::Fleet, body),
    ))
}

fn statuses(fleet: &FleetSummary) -> Markup {
    let names = ["collecting", "gated", "active"];
    let total: i64 = fleet.by_status.iter().sum();
    let data: Vec<Bar> = names
        .iter()
        .zip(fleet.by_status)
        .map(|(name, n)| Bar {
            label: (*name).to_string(),
            value: n as f64,
            title: format!("{name}: {n} users"),
        })
        .collect();
    html! {
        h2 { "Users by status" }
        section.chart {
            (bars("chart-status", "Users by status", &data, Axis::Categories, None))
            table #statuses {
                thead { tr { th { "status" } th.n { "users" } } }
                tbody {
                    @for (name, n) in names.iter().zip(fleet.by_status) {
                        tr { td { (name) } td.n data-figure={ "status-" (name) } { (n) } }
                    }
                    tr { th { "all" } th.n data-figure="users" { (total) } }
                }
            }
        }
    }
}

fn verdicts(fleet: &FleetSummary) -> Markup {
    let data: Vec<Bar> = fleet
        .by_step
        .iter()
        .map(|(verdict, step, n)| Bar {
            label: step.as_str().to_string(),
            value: *n as f64,
            title: format!("{verdict:?}, {}: {n} users", step.describe()).to_lowercase(),
        })
        .collect();
    html! {
        h2 { "Latest gate verdicts, by the step that settled them" }
        section.chart {
            (bars("chart-steps", "Latest verdicts by step", &data, Axis::Categories, None))
            table #steps {
                thead { tr { th { "verdict" } th { "step" } th { "why" } th.n { "users" } } }
                tbody {
                    @for (verdict, step, n) in &fleet.by_step {
                        tr {
                            td { (format!("{verdict:?}").to_lowercase()) }
                            td { (step.as_str()) }
                            td { (step.describe()) }
                            td.n data-figure={ "step-" (step.as_str()) } { (n) }
                        }
                    }
                }
            }
        }
    }
}

/// A histogram over [0, 1] in [`BINS`] bins with the gate's `threshold` marked.
fn distribution(id: &str, title: &str, counts: &[i64], threshold: f64, setting: &str) -> Markup {
    let width = 1.0 / counts.len().max(1) as f64;
    let range = |i: usize| (width * i as f64, width * (i + 1) as f64);
    let data: Vec<Bar> = counts
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let (low, high) = range(i);
            Bar {
                label: format!("{low:.1}"),
                value: *n as f64,
                title: format!("{low:.2}–{high:.2}: {n} users"),
            }
        })
        .collect();
    let marker = Marker {
        at: threshold,
        label: format!("{setting} {threshold}"),
    };
    let total: i64 = counts.iter().sum();
    html! {
        h2 { (title) }
        section.chart {
            (bars(&format!("chart-{id}"), title, &data, Axis::Unit, Some(&marker)))
            div.scroll {
                table {
                    thead { tr { th { "from" } th { "to" } th.n { "users" } } }
                    tbody {
                        @for (i, n) in counts.iter().enumerate() {
                            @let (low, high) = range(i);
                            tr { td { (format!("{low:.2}")) } td { (format!("{high:.2}")) } td.n { (n) } }
                        }
                        tr { th colspan="2" { "all" } th.n data-figure={ (id) "-users" } { (total) } }
                    }
                }
            }
            p.note { "The dashed line is the gate's " code { (setting) } " (" (percent(threshold)) ")." }
        }
    }
}

fn activity(minutes: &[Minute], decisions: u64, feedback: u64, started_ms: i64) -> Markup {
    let series = |count: fn(&Minute) -> u64, what: &str| -> Vec<Bar> {
        minutes
            .iter()
            .map(|m| Bar {
                label: time_of_day(m.start_ms),
                value: count(m) as f64,
                title: format!(
                    "{}–{}: {} {what}",
                    time_of_day(m.start_ms),
                    time_of_day(m.end_ms),
                    count(m)
                ),
            })
            .collect()
    };
    html! {
        h2 { "This process: decisions and feedback per minute" }
        p.note {
            "These counters are this process's own, since it started at "
            (Timestamp::from_unix_ms(started_ms).to_rfc3339())
            ": each replica of a deployment counts what it served. The last bar is the minute so far."
        }
        dl.figures {
            (figure("decisions", "Decisions served", &decisions.to_string()))
            (figure("feedback", "Feedback events stored", &feedback.to_string()))
        }
        section.chart {
            (bars("chart-decisions", "Decisions per minute", &series(|m| m.decisions, "decisions"), Axis::Categories, None))
            (bars("chart-feedback", "Feedback per minute", &series(|m| m.feedback, "feedback events"), Axis::Categories, None))
            div.scroll {
                table {
                    thead { tr { th { "from" } th { "to" } th.n { "decisions" } th.n { "feedback" } } }
                    tbody {
                        @for m in minutes.iter().rev() {
                            tr {
                                td { (time_of_day(m.start_ms)) } td { (time_of_day(m.end_ms)) }
                                td.n { (m.decisions) } td.n { (m.feedback) }
                            }
                        }
                    }
                }
            }
        }
    }
}

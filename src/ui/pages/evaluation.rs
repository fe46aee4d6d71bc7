//! `/ui/evaluation`: the paper's TABLE III for a chosen set of users (the same selection as
//! `GET /v1/evaluation`, from a GET form): the matrix as a heat map, its means, and the
//! population model's row.

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use maud::{Markup, html};

use super::{RatioTexts, figure, ratio};
use crate::http::evaluation::{Evaluation, MAX_USERS, evaluate};
use crate::http::extract::QueryParams;
use crate::http::state::AppState;
use crate::ui::charts::heat_map;
use crate::ui::layout::{PageError, Section, html_response, invalid_input, page};
use crate::ui::session::Viewer;

/// `GET /ui/evaluation?users=a,b`.
pub async fn show(
    viewer: Viewer,
    State(state): State<AppState>,
    query: QueryParams,
) -> Result<Response, PageError> {
    let users = query.get("users").map(str::trim).filter(|u| !u.is_empty());
    let (status, result) = match evaluate(&state, users).await {
        Ok(evaluation) => (StatusCode::OK, matrix(&evaluation)),
        Err(e) => invalid_input(e)?,
    };
    let body = html! {
        form.query method="get" action="/ui/evaluation" {
            label for="users" { "Users" }
            input #users type="text" name="users" value=(users.unwrap_or(""))
                placeholder="comma-separated ids; empty for the first users with demonstrations";
            button type="submit" { "Evaluate" }
        }
        p.note {
            "Row i, column j: user j's published personal model on user i's demonstrations, as in "
            "the paper's TABLE III; hovering a cell reads \"j's model on i\". At most " (MAX_USERS) " users; by default the first "
            (MAX_USERS) " with demonstrations."
        }
        (result)
    };
    Ok(html_response(
        status,
        page("Evaluation", Some(&viewer), Section::Evaluation, body),
    ))
}

fn matrix(e: &Evaluation) -> Markup {
    let mut rows = e.users.clone();
    rows.push("population".to_string());
    let mut cells = e.matrix.clone();
    cells.push(e.population.clone());
    let n = e.users.len();
    // Short, since a matrix of 200 users has 40 000: whose model, on whose demonstrations.
    let describe = |i: usize, j: usize| {
        if i == n {
            format!("population model on {}", e.users[j])
        } else {
            format!("{}'s model on {}", e.users[j], e.users[i])
        }
    };
    let texts = RatioTexts::of(&e.matrix);
    html! {
        dl.figures {
            (figure("users", "Users", &n.to_string()))
            (figure("customized-mean", "Customized mean (diagonal)", &ratio(e.customized_mean)))
            (figure("non-customized-mean", "Non-customized mean (off-diagonal)", &ratio(e.non_customized_mean)))
        }
        @if n == 0 {
            p { "No users with demonstrations yet." }
        } @else {
            section.chart {
                (heat_map("chart-matrix", "Accuracy of each user's model on each user's demonstrations",
                    &rows, &e.users, &cells, describe))
                div.scroll {
                    table.matrix {
                        thead {
                            tr {
                                th { "demonstrations of ↓ / model of →" }
                                @for u in &e.users { th.n { (u) } }
                            }
                        }
                        tbody {
                            @for (i, row) in e.matrix.iter().enumerate() {
                                tr {
                                    th { (e.users[i]) }
                                    @for value in row { td { (texts.get(*value)) } }
                                }
                            }
                        }
                    }
                }
            }
            h2 { "The population model on each user's demonstrations" }
            div.scroll {
                table {
                    thead { tr { th { "user" } th.n { "own model" } th.n { "population model" } } }
                    tbody {
                        @for (i, u) in e.users.iter().enumerate() {
                            tr {
                                td { (u) }
                                td.n { (ratio(e.matrix[i][i])) }
                                td.n { (ratio(e.population[i])) }
                            }
                        }
                    }
                }
            }
        }
    }
}

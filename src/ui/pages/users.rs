//! `/ui/users`: the user list, searched by id prefix and paged by the API's seek cursor
//! (the same page `GET /v1/users` answers).

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use maud::{Markup, html};
use percent_encoding::{AsciiSet, NON_ALPHANUMERIC, utf8_percent_encode};

use super::ratio;
use crate::domain::ids::UserId;
use crate::http::error::ApiError;
use crate::http::extract::QueryParams;
use crate::http::state::AppState;
use crate::http::users::{UserPage, page as user_page};
use crate::store::users::UserPrefix;
use crate::ui::layout::{PageError, Section, html_response, invalid_input, page};
use crate::ui::session::Viewer;

/// Users per page.
const PAGE: u32 = 50;

/// `GET /ui/users?prefix=…&cursor=…`.
pub async fn show(
    viewer: Viewer,
    State(state): State<AppState>,
    query: QueryParams,
) -> Result<Response, PageError> {
    let prefix_text = query.get("prefix").unwrap_or("").trim();
    let listed = async {
        let prefix = UserPrefix::parse(prefix_text).map_err(|d| ApiError::field("/prefix", d))?;
        let after = match query.get("cursor").filter(|c| !c.is_empty()) {
            None => None,
            Some(c) => {
                Some(UserId::parse_stored(c).map_err(|e| ApiError::field("/cursor", e.detail))?)
            }
        };
        user_page(&state, after.as_ref(), &prefix, PAGE).await
    };
    let (status, result) = match listed.await {
        Ok(users) => (StatusCode::OK, list(&users, prefix_text)),
        Err(e) => invalid_input(e)?,
    };
    let body = html! {
        form.query method="get" action="/ui/users" {
            label for="prefix" { "User id starts with" }
            input #prefix type="text" name="prefix" value=(prefix_text);
            button type="submit" { "Search" }
        }
        (result)
    };
    Ok(html_response(
        status,
        page("Users", Some(&viewer), Section::Users, body),
    ))
}

/// What a link's path segment or query value escapes: everything but the user-id alphabet.
const ESCAPED: &AsciiSet = &NON_ALPHANUMERIC
    .remove(b'-')
    .remove(b'.')
    .remove(b'_')
    .remove(b':');

/// A path segment or query value, percent-encoded.
pub fn encoded(text: &str) -> String {
    utf8_percent_encode(text, ESCAPED).to_string()
}

fn list(users: &UserPage, prefix: &str) -> Markup {
    html! {
        @if users.users.is_empty() {
            p { "No users" @if !prefix.is_empty() { " whose id starts with " code { (prefix) } } "." }
        } @else {
            table #users {
                thead {
                    tr {
                        th { "user" } th { "status" } th.n { "version" } th.n { "feedback" }
                        th.n { "consistency" } th.n { "train" } th.n { "validation" } th.n { "test" }
                    }
                }
                tbody {
                    @for u in &users.users {
                        tr {
                            td { a href={ "/ui/users/" (encoded(&u.user_id)) } { (u.user_id) } }
                            td { (format!("{:?}", u.status).to_lowercase()) }
                            td.n { (u.active_version.map_or("–".into(), |v| v.to_string())) }
                            td.n { (u.feedback_events) }
                            td.n { (ratio(u.consistency_ratio)) }
                            td.n { (ratio(u.accuracy.train)) }
                            td.n { (ratio(u.accuracy.validation)) }
                            td.n { (ratio(u.accuracy.test)) }
                        }
                    }
                }
            }
        }
        @if let Some(cursor) = &users.next_cursor {
            p {
                a rel="next" href={ "/ui/users?prefix=" (encoded(prefix)) "&cursor=" (encoded(cursor)) } { "Next page →" }
            }
        }
    }
}

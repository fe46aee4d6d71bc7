//! `/ui/login` and `/ui/logout`: opening a session with a `dashboard` or `admin` token
//! typed into a form, and ending it. The token travels only in the form's body; no answer,
//! page or log line repeats it.

use axum::Form;
use axum::extract::State;
use axum::extract::rejection::FormRejection;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Redirect, Response};
use maud::{Markup, html};
use serde::Deserialize;

use crate::auth::Principal;
use crate::domain::timestamp::Timestamp;
use crate::http::state::AppState;
use crate::ui::layout::{Section, html_response, page, secured};
use crate::ui::session::{Viewer, may_read};

/// The form's one field.
#[derive(Deserialize)]
pub struct LoginForm {
    token: Option<String>,
}

fn form(message: Option<&str>) -> Markup {
    html! {
        @if let Some(message) = message {
            p.error role="alert" { (message) }
        }
        form.query method="post" action="/ui/login" {
            label for="token" { "API token" }
            input #token type="password" name="token" autocomplete="off" required;
            button type="submit" { "Sign in" }
        }
        p.note {
            "A dashboard or admin token opens the pages until the session ends (8 hours by default, "
            code { "--ui-session-secs" } "); " code { "tactician token create --role dashboard" }
            " makes one."
        }
    }
}

fn login_page(status: StatusCode, message: Option<&str>) -> Response {
    html_response(status, page("Sign in", None, Section::None, form(message)))
}

/// `GET /ui/login`: the form, or, on a server without authentication, a note that the pages
/// are open.
pub async fn show(State(state): State<AppState>, headers: HeaderMap) -> Response {
    match Viewer::of(&state, &headers) {
        Some(Viewer::Open) => html_response(
            StatusCode::OK,
            page(
                "Sign in",
                Some(&Viewer::Open),
                Section::None,
                html! { p { "This server runs without authentication: the pages are open. " a href="/ui/" { "Go to the fleet" } } },
            ),
        ),
        viewer @ Some(Viewer::Token { .. }) => html_response(
            StatusCode::OK,
            page(
                "Sign in",
                viewer.as_ref(),
                Section::None,
                html! { p { "You are signed in. " a href="/ui/" { "Go to the fleet" } } (form(None)) },
            ),
        ),
        None => login_page(StatusCode::OK, None),
    }
}

/// `POST /ui/login`: checks the token and opens a session on it (`303` to the fleet), or
/// shows the form again saying why not: `401` for a token that is not valid, `403` for one
/// whose role may not read the dashboard.
pub async fn submit(
    State(state): State<AppState>,
    body: Result<Form<LoginForm>, FormRejection>,
) -> Response {
    if state.tokens.is_open() {
        return secured(Redirect::to("/ui/").into_response());
    }
    let body = match body {
        Ok(Form(body)) => body,
        Err(rejection) => {
            let message = "Send the form as application/x-www-form-urlencoded with a token field.";
            return login_page(rejection.status(), Some(message));
        }
    };
    let token = body.token.unwrap_or_default();
    let token = token.trim();
    if token.is_empty() {
        return login_page(StatusCode::UNPROCESSABLE_ENTITY, Some("Enter a token."));
    }
    let presented = format!("Bearer {token}");
    let (id, role) = match state.tokens.authenticate(Some(&presented)) {
        Ok(Principal::Token { id, role, .. }) => (id, role),
        Ok(Principal::Anonymous) | Err(_) => {
            return login_page(
                StatusCode::UNAUTHORIZED,
                Some("That token is not valid: it is unknown or revoked."),
            );
        }
    };
    if !may_read(role) {
        let message = format!(
            "A {} token cannot open the dashboard: it may only {}. Sign in with a dashboard or admin token.",
            role.as_str(),
            match role {
                crate::domain::role::Role::Hmi =>
                    "post its own user's feedback and read that user's model",
                _ => "ask for decisions",
            }
        );
        return login_page(StatusCode::FORBIDDEN, Some(&message));
    }
    let lifetime_ms =
        i64::try_from(state.ui.cookie.lifetime_secs.saturating_mul(1000)).unwrap_or(i64::MAX);
    let expires = Timestamp::unix_ms_now().saturating_add(lifetime_ms);
    let value = state.ui.key.issue(&id, expires);
    tracing::info!(token_id = %id, role = role.as_str(), "dashboard session opened");
    let mut response = secured(Redirect::to("/ui/").into_response());
    response
        .headers_mut()
        .insert(header::SET_COOKIE, state.ui.cookie.open(&value));
    response
}

/// `POST /ui/logout`: removes the session cookie and shows the form (`303`).
pub async fn logout(State(state): State<AppState>) -> Response {
    let mut response = secured(Redirect::to("/ui/login").into_response());
    let headers = response.headers_mut();
    headers.insert(header::SET_COOKIE, state.ui.cookie.clear());
    headers.insert("clear-site-data", HeaderValue::from_static("\"cookies\""));
    response
}

//! The dashboard: read-only pages for fleet engineers under `/ui`, server-rendered HTML that
//! works with JavaScript off, with charts drawn on the server as inline SVG.
//!
//! - [`session`]: signing in with a `dashboard` or `admin` token, the signed cookie, and who
//!   is looking ([`session::Viewer`], which sends a page without a session to the form).
//! - [`layout`]: the frame around every page, the headers every answer carries (a content
//!   security policy that allows nothing from outside), the stylesheet, error pages.
//! - [`charts`]: the SVG charts. [`pages`]: one module per page.
//!
//! The pages read through the same functions as the JSON API, so they show its figures.

pub mod charts;
pub mod layout;
pub mod pages;
pub mod session;

use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::{MethodRouter, get, post};

use crate::http::state::AppState;
use layout::{error_page, secured};
use pages::{evaluation, fleet, login, user, users};
use session::{CookiePolicy, SessionKey, Viewer};

/// What the pages need beside the API's services.
pub struct UiSettings {
    /// Signs session cookies.
    pub key: SessionKey,
    /// How they are set.
    pub cookie: CookiePolicy,
    /// The gate's consistency threshold, marked on the fleet's distribution.
    pub min_consistency: f64,
    /// The gate's validation threshold, marked on the accuracy distribution.
    pub min_validation_accuracy: f64,
    /// When this process started, ms since the epoch (its counters count from then).
    pub started_ms: i64,
}

/// The dashboard's routes.
pub fn routes() -> Vec<(&'static str, MethodRouter<AppState>)> {
    vec![
        (
            "/ui",
            get(|| async { secured(Redirect::permanent("/ui/").into_response()) }),
        ),
        ("/ui/", get(fleet::show)),
        ("/ui/style.css", get(layout::stylesheet)),
        ("/ui/login", get(login::show).post(login::submit)),
        ("/ui/logout", post(login::logout)),
        ("/ui/evaluation", get(evaluation::show)),
        ("/ui/users", get(users::show)),
        ("/ui/users/{user_id}", get(user::show)),
        ("/ui/{*rest}", get(unknown)),
    ]
}

/// A page that does not exist: `404`, as a page (the login form first, without a session).
async fn unknown(State(state): State<AppState>, headers: HeaderMap) -> Response {
    match Viewer::of(&state, &headers) {
        Some(viewer) => error_page(
            StatusCode::NOT_FOUND,
            "There is no such page.",
            Some(&viewer),
        ),
        None => secured(Redirect::to("/ui/login").into_response()),
    }
}

//! The pages' frame: the document around every page, its navigation and sign-out, the
//! stylesheet, the headers every `/ui` answer carries, and the error pages.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use maud::{DOCTYPE, Markup, html};

use super::session::Viewer;
use crate::http::error::ApiError;

/// Nothing from outside the service: styles from `/ui/style.css` only, no scripts, no
/// frames, forms that post back here.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; style-src 'self'; img-src 'self'; \
     form-action 'self'; frame-ancestors 'none'; base-uri 'none'";

/// `response` with the headers every `/ui` answer carries: the content security policy,
/// no sniffing, no referrer, no caching (the pages show live, access-controlled data).
pub fn secured(mut response: Response) -> Response {
    let headers = response.headers_mut();
    for (name, value) in [
        (
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        ),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
        (
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        ),
        (header::CACHE_CONTROL, HeaderValue::from_static("no-store")),
        (header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY")),
    ] {
        headers.insert(name, value);
    }
    response
}

/// An HTML answer.
pub fn html_response(status: StatusCode, markup: Markup) -> Response {
    let mut response = (status, markup.into_string()).into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/html; charset=utf-8"),
    );
    secured(response)
}

/// The sections of the navigation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// `/ui/`.
    Fleet,
    /// `/ui/evaluation`.
    Evaluation,
    /// `/ui/users` and each user's page.
    Users,
    /// The login form and error pages.
    None,
}

/// A whole page: `title`, the navigation with `section` marked, who is signed in, `body`.
pub fn page(title: &str, viewer: Option<&Viewer>, section: Section, body: Markup) -> Markup {
    let link = |href: &str, label: &str, this: Section| {
        html! {
            @if this == section {
                a href=(href) aria-current="page" { (label) }
            } @else {
                a href=(href) { (label) }
            }
        }
    };
    html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { (title) " · Tactician" }
                link rel="stylesheet" href="/ui/style.css";
            }
            body {
                header {
                    strong { "Tactician" }
                    nav {
                        (link("/ui/", "Fleet", Section::Fleet))
                        (link("/ui/evaluation", "Evaluation", Section::Evaluation))
                        (link("/ui/users", "Users", Section::Users))
                    }
                    @match viewer {
                        Some(Viewer::Token { id, role }) => {
                            form.session method="post" action="/ui/logout" {
                                span { "Signed in with " (role.as_str()) " token " code { (id) } }
                                button type="submit" { "Sign out" }
                            }
                        }
                        Some(Viewer::Open) => {
                            span.session { "Open: this server runs without authentication" }
                        }
                        None => {}
                    }
                }
                main {
                    h1 { (title) }
                    (body)
                }
            }
        }
    }
}

/// An error page with `status`.
pub fn error_page(status: StatusCode, detail: &str, viewer: Option<&Viewer>) -> Response {
    let title = status.canonical_reason().unwrap_or("Error");
    html_response(
        status,
        page(
            title,
            viewer,
            Section::None,
            html! { p.error { (detail) } p { a href="/ui/" { "Back to the fleet" } } },
        ),
    )
}

/// What a page shows in place of its content for input that breaks a rule (`422`, with each
/// field's reason); any other failure is the error page.
pub fn invalid_input(e: ApiError) -> Result<(StatusCode, Markup), PageError> {
    match e {
        ApiError::Invalid(errors) => {
            let detail: Vec<&str> = errors.iter().map(|e| e.detail.as_str()).collect();
            Ok((
                StatusCode::UNPROCESSABLE_ENTITY,
                html! { p.error role="alert" { (detail.join("; ")) } },
            ))
        }
        other => Err(other.into()),
    }
}

/// A failed page: the API's error as a page with the same status (and the same generic
/// detail for server-side failures, which the API's error logs).
pub struct PageError(pub ApiError);

impl From<ApiError> for PageError {
    fn from(e: ApiError) -> Self {
        Self(e)
    }
}

impl From<crate::store::StoreError> for PageError {
    fn from(e: crate::store::StoreError) -> Self {
        Self(e.into())
    }
}

impl IntoResponse for PageError {
    fn into_response(self) -> Response {
        let status = self.0.status();
        let detail = match &self.0 {
            ApiError::Internal(detail) => {
                tracing::error!(error = %detail, "internal error on a dashboard page");
                "an internal error occurred".to_string()
            }
            ApiError::Unavailable(detail) => {
                tracing::warn!(error = %detail, "store unavailable for a dashboard page");
                "the database cannot take requests right now; retry shortly".to_string()
            }
            ApiError::Invalid(errors) => errors
                .iter()
                .map(|e| e.detail.as_str())
                .collect::<Vec<_>>()
                .join("; "),
            other => other.to_string(),
        };
        let mut response = error_page(status, &detail, None);
        if status == StatusCode::SERVICE_UNAVAILABLE {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        response
    }
}

/// `GET /ui/style.css`.
pub async fn stylesheet() -> Response {
    let mut response = STYLESHEET.into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/css; charset=utf-8"),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    response
}

const STYLESHEET: &str = "\
:root { color-scheme: light; font-family: system-ui, sans-serif; color: #1d2733; }
body { margin: 0; background: #f5f7fa; }
header { display: flex; gap: 1.5rem; align-items: center; padding: .6rem 1.5rem; background: #1d2733; color: #fff; }
header a { color: #cfe0f5; margin-right: 1rem; text-decoration: none; }
header a[aria-current] { color: #fff; font-weight: 600; border-bottom: 2px solid #6fb1ff; }
.session { margin-left: auto; display: flex; gap: .6rem; align-items: center; font-size: .9rem; }
main { padding: 1rem 1.5rem 3rem; max-width: 90rem; }
h1 { font-size: 1.5rem; margin: .5rem 0 1rem; }
h2 { font-size: 1.15rem; margin: 2rem 0 .5rem; }
section.chart { display: flex; flex-wrap: wrap; gap: 1.5rem; align-items: flex-start; background: #fff; padding: 1rem; border-radius: 6px; box-shadow: 0 1px 2px #0002; }
svg { background: #fff; max-width: 100%; height: auto; }
svg text { font-size: 11px; }
svg text:not([fill]) { fill: #3b4754; }
table { border-collapse: collapse; font-size: .85rem; background: #fff; }
th, td { padding: .2rem .6rem; border-bottom: 1px solid #e3e8ee; text-align: left; }
td.n, th.n, table.matrix td { text-align: right; font-variant-numeric: tabular-nums; }
.scroll { max-height: 28rem; overflow: auto; }
dl.figures { display: grid; grid-template-columns: max-content auto; gap: .2rem 1rem; background: #fff; padding: 1rem; border-radius: 6px; }
dl.figures dt { color: #5b6775; }
dl.figures dd { margin: 0; font-weight: 600; }
.error { color: #a3142c; font-weight: 600; }
.note { color: #5b6775; font-size: .85rem; }
form.query { display: flex; gap: .6rem; align-items: center; margin: .5rem 0 1rem; }
input[type=text], input[type=password] { padding: .3rem .5rem; min-width: 20rem; }
button { padding: .3rem .8rem; }
";

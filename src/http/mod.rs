//! The HTTP layer: routes, middleware and the OpenAPI document.
//!
//! - [`error`]: the one error type and problem+json.
//! - [`extract`]: our JSON body, path and query extractors.
//! - [`parse`]: request JSON → domain values, with a pointer for every bad field.
//! - [`decisions`], [`feedback`], [`models`], [`evaluation`], [`users`], [`ops`]: handlers.

pub mod decisions;
pub mod error;
pub mod evaluation;
pub mod extract;
pub mod feedback;
pub mod models;
pub mod ops;
pub mod parse;
pub mod users;

use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{delete, get, post};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;

use crate::app::AppState;
use error::problem_response;

/// Body limit of every route but the batch route.
pub const BODY_LIMIT: usize = 64 * 1024;
/// Body limit of the batch route.
pub const BATCH_BODY_LIMIT: usize = 1024 * 1024;

/// The OpenAPI 3.1 document, generated from the handlers and types.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "Tactician",
        version = "1.0.0",
        description = "Learns each in-vehicle user's personal tactic for discretionary lane-change initiation from yes/no feedback, and serves it."
    ),
    paths(
        decisions::decide,
        decisions::batch,
        feedback::post_feedback,
        feedback::post_demonstration,
        models::user_model,
        models::versions,
        models::users,
        models::population,
        evaluation::evaluation,
        users::erase,
        ops::healthz,
        ops::readyz,
        ops::metrics,
        ops::openapi,
    )
)]
pub struct ApiDoc;

/// The generated document as pretty JSON, as committed under `openapi/`.
pub fn openapi_json() -> String {
    ApiDoc::openapi()
        .to_pretty_json()
        .map(|mut s| {
            s.push('\n');
            s
        })
        .unwrap_or_default()
}

/// Every route with its middleware.
pub fn router(state: AppState, request_timeout: Duration) -> Router {
    let api = Router::new()
        .route("/v1/users/{user_id}/decisions", post(decisions::decide))
        .route(
            "/v1/decisions/batch",
            post(decisions::batch).layer(DefaultBodyLimit::max(BATCH_BODY_LIMIT)),
        )
        .route(
            "/v1/users/{user_id}/feedback",
            post(feedback::post_feedback),
        )
        .route(
            "/v1/users/{user_id}/demonstrations",
            post(feedback::post_demonstration),
        )
        .route("/v1/users/{user_id}/model", get(models::user_model))
        .route("/v1/users/{user_id}/model/versions", get(models::versions))
        .route("/v1/users/{user_id}", delete(users::erase))
        .route("/v1/users", get(models::users))
        .route("/v1/population/model", get(models::population))
        .route("/v1/evaluation", get(evaluation::evaluation))
        .route("/healthz", get(ops::healthz))
        .route("/readyz", get(ops::readyz))
        .route("/metrics", get(ops::metrics))
        .route("/openapi.json", get(ops::openapi))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(BODY_LIMIT));
    api.layer(middleware::map_response(problem_for_bare_errors))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            request_timeout,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

async fn not_found(request: Request) -> Response {
    problem_response(
        StatusCode::NOT_FOUND,
        format!("no route for {} {}", request.method(), request.uri().path()),
        None,
    )
}

/// Gives error responses produced outside our handlers (405, a timeout) the problem+json
/// shape every other error has.
async fn problem_for_bare_errors(response: Response) -> Response {
    let status = response.status();
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/problem+json"));
    if status.as_u16() < 400 || is_problem {
        return response;
    }
    let detail = match status {
        StatusCode::METHOD_NOT_ALLOWED => "this method is not allowed on this route".to_string(),
        StatusCode::SERVICE_UNAVAILABLE => "the request took too long; retry shortly".to_string(),
        other => other.canonical_reason().unwrap_or("error").to_string(),
    };
    let mut problem = problem_response(status, detail, None);
    if let Some(allow) = response.headers().get(header::ALLOW) {
        problem.headers_mut().insert(header::ALLOW, allow.clone());
    }
    problem
}

/// Counts and times every request by its route template.
async fn track(State(state): State<AppState>, request: Request<Body>, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let method = request.method().to_string();
    let started = Instant::now();
    let response = next.run(request).await;
    state.metrics.record_request(
        &method,
        &route,
        response.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    response
}

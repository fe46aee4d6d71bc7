//! The HTTP layer: routes, middleware and the OpenAPI document.
//!
//! - [`edge`]: the one middleware in front of every route (shedding, auth, timeout, metrics).
//! - [`auth`]: who is calling and whether they may.
//! - [`error`]: the one error type and problem+json.
//! - [`extract`]: our raw body, path and query extractors; [`json`]: sized JSON answers.
//! - [`body`]: request bodies, each one documented type that parses it; [`parse`]: the
//!   field-by-field explanation of a body that does not, with a pointer for every bad field.
//! - [`responses`]: the problem+json answers several operations document.
//! - [`fingerprint`]: what tells a retried event from a conflicting one.
//! - [`state`]: what every handler shares; [`serve`]: accepting connections, with their
//!   limits.
//! - [`decisions`], [`feedback`], [`models`], [`evaluation`], [`users`], [`tokens`],
//!   [`exploration`], [`ops`]: handlers.

pub mod auth;
pub mod body;
pub mod decisions;
pub mod edge;
pub mod error;
pub mod evaluation;
pub mod exploration;
pub mod extract;
pub mod feedback;
pub mod fingerprint;
pub mod json;
pub mod models;
pub mod ops;
pub mod parse;
pub mod responses;
pub mod serve;
pub mod state;
pub mod tokens;
pub mod users;

use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::response::Response;
use axum::routing::{MethodRouter, delete, get, post};
use tower_http::cors::{AllowOrigin, CorsLayer};
use utoipa::OpenApi;

use error::problem_response;
use state::AppState;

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
        users::list,
        models::population,
        evaluation::evaluation,
        users::erase,
        ops::healthz,
        ops::readyz,
        ops::metrics,
        ops::openapi,
        tokens::create,
        tokens::list,
        tokens::revoke,
        exploration::get_switch,
        exploration::put_switch,
    ),
    modifiers(&BearerAuth),
    components(schemas(error::Problem)),
    security(("bearer" = []))
)]
pub struct ApiDoc;

/// Declares the bearer scheme, and adds to every operation the answers the middleware can
/// give before its handler runs: `401`, `403` and `429` where a token is needed, `503` (load
/// shedding, timeout) everywhere.
struct BearerAuth;

const PUBLIC_PATHS: [&str; 3] = ["/healthz", "/readyz", "/openapi.json"];

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
        use utoipa::openapi::{ContentBuilder, Ref, ResponseBuilder};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
        let problem = |description: &str| {
            ResponseBuilder::new()
                .description(description)
                .content(
                    "application/problem+json",
                    ContentBuilder::new()
                        .schema(Some(Ref::from_schema_name("Problem")))
                        .build(),
                )
                .build()
        };
        for (path, item) in openapi.paths.paths.iter_mut() {
            let public = PUBLIC_PATHS.contains(&path.as_str());
            for op in [
                &mut item.get,
                &mut item.post,
                &mut item.put,
                &mut item.delete,
            ]
            .into_iter()
            .flatten()
            {
                let responses = &mut op.responses.responses;
                if !public {
                    for (code, text) in [
                        ("401", "Missing, malformed, unknown or revoked bearer token"),
                        ("403", "The token's role may not call this operation"),
                        ("429", "The token's rate limit is exceeded; see Retry-After"),
                    ] {
                        responses
                            .entry(code.to_string())
                            .or_insert_with(|| problem(text).into());
                    }
                }
                responses.entry("503".to_string()).or_insert_with(|| {
                    problem(
                        "At capacity, timed out, or the database is unavailable; see Retry-After",
                    )
                    .into()
                });
            }
        }
    }
}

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

/// Limits of the HTTP edge.
#[derive(Debug, Clone)]
pub struct EdgeSettings {
    /// Longest time a request may take.
    pub request_timeout: Duration,
    /// Requests handled at once; beyond it requests are shed with `503`.
    pub max_concurrent_requests: usize,
    /// Origins allowed by CORS; none by default.
    pub cors_allowed_origins: Vec<String>,
}

/// Every route: its template and its handlers; the dashboard's last.
fn routes() -> Vec<(&'static str, MethodRouter<AppState>)> {
    let mut routes = vec![
        ("/v1/users/{user_id}/decisions", post(decisions::decide)),
        ("/v1/decisions/batch", post(decisions::batch)),
        (
            "/v1/users/{user_id}/feedback",
            post(feedback::post_feedback),
        ),
        (
            "/v1/users/{user_id}/demonstrations",
            post(feedback::post_demonstration),
        ),
        ("/v1/users/{user_id}/model", get(models::user_model)),
        ("/v1/users/{user_id}/model/versions", get(models::versions)),
        ("/v1/users/{user_id}", delete(users::erase)),
        ("/v1/users", get(users::list)),
        ("/v1/population/model", get(models::population)),
        ("/v1/evaluation", get(evaluation::evaluation)),
        ("/healthz", get(ops::healthz)),
        ("/readyz", get(ops::readyz)),
        ("/metrics", get(ops::metrics)),
        ("/openapi.json", get(ops::openapi)),
        ("/v1/tokens", post(tokens::create).get(tokens::list)),
        ("/v1/tokens/{id}", delete(tokens::revoke)),
        (
            "/v1/exploration",
            get(exploration::get_switch).put(exploration::put_switch),
        ),
    ];
    routes.extend(crate::ui::routes());
    routes
}

/// Which routes a process serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// Every route (`--role all` and `api`).
    Api,
    /// Only liveness, readiness and metrics (`--role worker`), for health checks and
    /// scraping.
    Operations,
}

impl Surface {
    fn serves(self, template: &str) -> bool {
        self == Self::Api || ["/healthz", "/readyz", "/metrics"].contains(&template)
    }
}

/// Every route template, as metrics label it.
pub fn route_templates() -> Vec<&'static str> {
    routes().into_iter().map(|(template, _)| template).collect()
}

/// Every route behind its own [`edge::Edge`] (load shedding, auth, timeout, metrics),
/// problem+json for unknown routes and methods, and CORS when origins are configured. Body
/// limits are the [`extract::RawJson`] type's.
pub fn router(state: AppState, settings: &EdgeSettings, surface: Surface) -> Router {
    let edge = edge::Edge::new(
        state.clone(),
        settings.max_concurrent_requests,
        settings.request_timeout,
    );
    let api = routes()
        .into_iter()
        .filter(|(template, _)| surface.serves(template))
        .fold(Router::new(), |api, (template, methods)| {
            let guard = edge.at(template);
            let methods = methods.fallback(move |State(state): State<AppState>, request| {
                method_not_allowed(state, request, template)
            });
            api.route(template, methods.route_layer(guard))
        })
        .fallback(not_found);
    let api = match cors(&settings.cors_allowed_origins) {
        Some(cors) => api.layer(cors),
        None => api,
    };
    api.with_state(state)
}

fn cors(origins: &[String]) -> Option<CorsLayer> {
    let origins: Vec<HeaderValue> = origins
        .iter()
        .filter_map(|o| HeaderValue::from_str(o.trim()).ok())
        .collect();
    (!origins.is_empty()).then(|| {
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST, Method::PUT, Method::DELETE])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
            .max_age(Duration::from_secs(600))
    })
}

/// An unknown route, counted in metrics under the route [`edge::UNMATCHED`].
async fn not_found(State(state): State<AppState>, request: Request) -> Response {
    let detail = format!("no route for {} {}", request.method(), request.uri().path());
    unguarded(
        &state,
        &request,
        edge::UNMATCHED,
        StatusCode::NOT_FOUND,
        detail,
    )
}

/// A method `route` does not have; the router adds the `Allow` header. Counted in metrics
/// under the route's template.
async fn method_not_allowed(state: AppState, request: Request, route: &'static str) -> Response {
    let detail = "this method is not allowed on this route".to_string();
    unguarded(
        &state,
        &request,
        route,
        StatusCode::METHOD_NOT_ALLOWED,
        detail,
    )
}

/// The problem answer of a request no route's guard saw, counted in metrics.
fn unguarded(
    state: &AppState,
    request: &Request,
    route: &'static str,
    status: StatusCode,
    detail: String,
) -> Response {
    let started = Instant::now();
    let response = problem_response(status, detail, None);
    let response = edge::close_if_unread(response, edge::carries_body(request));
    edge::count_unguarded(state, request.method(), route, &response, started);
    response
}

//! The HTTP layer: routes, middleware and the OpenAPI document.
//!
//! - [`error`]: the one error type and problem+json.
//! - [`extract`]: our JSON body, path and query extractors.
//! - [`parse`]: request JSON → domain values, with a pointer for every bad field.
//! - [`decisions`], [`feedback`], [`models`], [`evaluation`], [`users`], [`ops`]: handlers.

pub mod auth;
pub mod decisions;
pub mod error;
pub mod evaluation;
pub mod extract;
pub mod feedback;
pub mod models;
pub mod ops;
pub mod parse;
pub mod tokens;
pub mod users;

use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use axum::error_handling::HandleErrorLayer;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{delete, get, post};
use tower::ServiceBuilder;
use tower::limit::GlobalConcurrencyLimitLayer;
use tower::load_shed::LoadShedLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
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
        tokens::create,
        tokens::list,
        tokens::revoke,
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
            for op in [&mut item.get, &mut item.post, &mut item.delete]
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

/// Every route with its middleware.
pub fn router(state: AppState, edge: &EdgeSettings) -> Router {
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
        .route("/v1/tokens", post(tokens::create).get(tokens::list))
        .route("/v1/tokens/{id}", delete(tokens::revoke))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::authorize,
        ))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(BODY_LIMIT));
    let mut app = api
        .layer(middleware::map_response(problem_for_bare_errors))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            edge.request_timeout,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(
            ServiceBuilder::new()
                .layer(HandleErrorLayer::new(shed))
                .layer(LoadShedLayer::new())
                .layer(GlobalConcurrencyLimitLayer::new(
                    edge.max_concurrent_requests.max(1),
                )),
        )
        // Server errors are logged once where they are handled (ApiError); a shed request is
        // not an error worth a log line, so the trace layer reports no failures itself.
        .layer(TraceLayer::new_for_http().on_failure(()));
    if let Some(cors) = cors(&edge.cors_allowed_origins) {
        app = app.layer(cors);
    }
    app.with_state(state)
}

/// Answers a request the concurrency limit has no room for, at once.
async fn shed(_: tower::BoxError) -> Response {
    problem_response(
        StatusCode::SERVICE_UNAVAILABLE,
        "the service is at capacity; retry shortly".into(),
        None,
    )
}

fn cors(origins: &[String]) -> Option<CorsLayer> {
    let origins: Vec<HeaderValue> = origins
        .iter()
        .filter_map(|o| HeaderValue::from_str(o.trim()).ok())
        .collect();
    (!origins.is_empty()).then(|| {
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
            .max_age(Duration::from_secs(600))
    })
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
        .map_or("unmatched", |p| static_route(p.as_str()));
    let method = static_method(request.method());
    let started = Instant::now();
    let response = next.run(request).await;
    state.metrics.record_request(
        method,
        route,
        response.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    response
}

/// Every route template, as metrics label it.
pub const ROUTES: [&str; 16] = [
    "/v1/users/{user_id}/decisions",
    "/v1/decisions/batch",
    "/v1/users/{user_id}/feedback",
    "/v1/users/{user_id}/demonstrations",
    "/v1/users/{user_id}/model",
    "/v1/users/{user_id}/model/versions",
    "/v1/users/{user_id}",
    "/v1/users",
    "/v1/population/model",
    "/v1/evaluation",
    "/v1/tokens",
    "/v1/tokens/{id}",
    "/healthz",
    "/readyz",
    "/metrics",
    "/openapi.json",
];

fn static_route(template: &str) -> &'static str {
    ROUTES
        .iter()
        .find(|r| **r == template)
        .copied()
        .unwrap_or("other")
}

fn static_method(method: &Method) -> &'static str {
    match *method {
        Method::GET => "GET",
        Method::POST => "POST",
        Method::DELETE => "DELETE",
        Method::HEAD => "HEAD",
        Method::OPTIONS => "OPTIONS",
        Method::PUT => "PUT",
        Method::PATCH => "PATCH",
        _ => "other",
    }
}

//! What every routed request passes through before its handler, in one middleware: load
//! shedding, authentication and authorisation, the request timeout, metrics and a debug log
//! line.
//!
//! One hand-written tower layer per route instead of a stack of them: axum boxes and clones
//! every layer once per route and per request, and on the decision path (a few microseconds
//! of work) that stack cost more than the handler (profiled with `perf` under
//! `benches/load/perf.sh decisions`). axum's `from_fn` in its place still boxed the route's
//! service and cloned the guard's state twice for every request.

use std::convert::Infallible;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::extract::Request;
use axum::http::{Method, StatusCode};
use axum::response::Response;
use tokio::sync::Semaphore;
use tower::{Layer, Service};

use super::auth;
use super::error::problem_response;
use crate::app::AppState;

/// The state of a route's guard ([`Guarded`]): the services, the limits of the HTTP edge,
/// and the route it guards (each route gets its own guard, so nothing has to look the
/// template up).
#[derive(Clone)]
pub struct Edge {
    app: AppState,
    limits: Arc<Limits>,
    route: &'static str,
}

struct Limits {
    /// One permit per request in progress; none left means shed.
    permits: Semaphore,
    request_timeout: Duration,
}

impl Edge {
    /// At most `max_concurrent` requests at once, each for at most `request_timeout`.
    pub fn new(app: AppState, max_concurrent: usize, request_timeout: Duration) -> Self {
        Self {
            app,
            limits: Arc::new(Limits {
                permits: Semaphore::new(max_concurrent.clamp(1, Semaphore::MAX_PERMITS)),
                request_timeout,
            }),
            route: "",
        }
    }

    /// The guard of the route `template`, sharing the limits with every other route.
    pub fn at(&self, template: &'static str) -> Self {
        Self {
            route: template,
            ..self.clone()
        }
    }
}

impl<S> Layer<S> for Edge {
    type Service = Guarded<S>;

    fn layer(&self, inner: S) -> Guarded<S> {
        Guarded {
            edge: Arc::new(self.clone()),
            inner,
        }
    }
}

/// A route's service behind its [`Edge`].
#[derive(Clone)]
pub struct Guarded<S> {
    edge: Arc<Edge>,
    inner: S,
}

impl<S> Service<Request> for Guarded<S>
where
    S: Service<Request, Response = Response, Error = Infallible> + Clone + Send + 'static,
    S::Future: Send,
{
    type Response = Response;
    type Error = Infallible;
    type Future = Pin<Box<dyn Future<Output = Result<Response, Infallible>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: Request) -> Self::Future {
        // The service that was polled ready serves this request; its clone the next one.
        let ready = self.inner.clone();
        let inner = std::mem::replace(&mut self.inner, ready);
        let edge = Arc::clone(&self.edge);
        Box::pin(async move { Ok(guard(&edge, request, inner).await) })
    }
}

/// Sheds the request at once with `503` when the service is at capacity, else authenticates
/// and authorises it, runs the handler under the timeout, and counts and times the answer
/// by its route template.
async fn guard<S>(edge: &Edge, request: Request, mut inner: S) -> Response
where
    S: Service<Request, Response = Response, Error = Infallible>,
{
    let started = Instant::now();
    let route = edge.route;
    let method = static_method(request.method());
    let response = match edge.limits.permits.try_acquire() {
        Err(_) => problem_response(
            StatusCode::SERVICE_UNAVAILABLE,
            "the service is at capacity; retry shortly".into(),
            None,
        ),
        Ok(_permit) => match auth::admit(&edge.app, route, request).await {
            Err(refused) => refused,
            Ok(request) => {
                let handled = async {
                    match inner.call(request).await {
                        Ok(response) => response,
                        Err(never) => match never {},
                    }
                };
                match tokio::time::timeout(edge.limits.request_timeout, handled).await {
                    Ok(response) => response,
                    Err(_) => problem_response(
                        StatusCode::SERVICE_UNAVAILABLE,
                        "the request took too long; retry shortly".into(),
                        None,
                    ),
                }
            }
        },
    };
    count(&edge.app, method, route, &response, started);
    response
}

/// The label of requests that matched no route, in metrics.
pub const UNMATCHED: &str = "unmatched";

/// Counts and times a request that no route's guard saw: an unknown route (`route` is
/// [`UNMATCHED`]) or a method the route does not have.
pub fn count_unguarded(
    app: &AppState,
    method: &Method,
    route: &'static str,
    response: &Response,
    started: Instant,
) {
    count(app, static_method(method), route, response, started);
}

fn count(
    app: &AppState,
    method: &'static str,
    route: &'static str,
    response: &Response,
    started: Instant,
) {
    let status = response.status().as_u16();
    let elapsed = started.elapsed();
    app.metrics.record_request(method, route, status, elapsed);
    tracing::debug!(
        method,
        route,
        status,
        micros = elapsed.as_micros() as u64,
        "request"
    );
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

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
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::extract::Request;
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::response::Response;
use tower::{Layer, Service};

use super::auth;
use super::error::problem_response;
use super::state::AppState;
use crate::metrics::RequestSeries;

/// The state of a route's guard ([`Guarded`]): the services, the limits of the HTTP edge,
/// and the route it guards (each route gets its own guard, so nothing has to look the
/// template up).
#[derive(Clone)]
pub struct Edge {
    app: AppState,
    limits: Arc<Limits>,
    route: &'static str,
    /// The latency series of the route's first successful answer, which nearly every later
    /// answer shares, held so that counting those needs no lookup.
    usual: OnceLock<Usual>,
}

/// A method and status, and their latency series on the guard's route.
#[derive(Clone)]
struct Usual {
    method: &'static str,
    status: u16,
    series: RequestSeries,
}

/// What the routes share: the count of requests in progress and the limits.
///
/// A counter, not a semaphore: requests never wait for a place, and releasing a tokio
/// semaphore permit locks its waiter list, one more lock both request threads take for every
/// request.
struct Limits {
    in_flight: AtomicUsize,
    max_concurrent: usize,
    request_timeout: Duration,
}

impl Limits {
    /// Takes a place for one more request, unless `max_concurrent` are in progress.
    fn enter(&self) -> bool {
        self.in_flight
            .fetch_update(Ordering::Acquire, Ordering::Relaxed, |n| {
                (n < self.max_concurrent).then_some(n + 1)
            })
            .is_ok()
    }

    /// Gives a place back.
    fn leave(&self) {
        self.in_flight.fetch_sub(1, Ordering::Release);
    }
}

impl Edge {
    /// At most `max_concurrent` requests at once, each for at most `request_timeout`.
    pub fn new(app: AppState, max_concurrent: usize, request_timeout: Duration) -> Self {
        Self {
            app,
            limits: Arc::new(Limits {
                in_flight: AtomicUsize::new(0),
                max_concurrent: max_concurrent.max(1),
                request_timeout,
            }),
            route: "",
            usual: OnceLock::new(),
        }
    }

    /// The guard of the route `template`, sharing the limits with every other route.
    pub fn at(&self, template: &'static str) -> Self {
        Self {
            route: template,
            usual: OnceLock::new(),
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
    S: Service<Request, Response = Response, Error = Infallible> + Send + 'static,
    S::Future: Send + 'static,
{
    type Response = Response;
    type Error = Infallible;
    type Future = Pin<Box<dyn Future<Output = Result<Response, Infallible>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    /// Sheds the request at once with `503` when the service is at capacity, else
    /// authenticates and authorises it and hands it to the route, whose answer it then
    /// awaits until the request timeout (counted from here); it counts and times every
    /// answer by its route template. Everything before the handler runs here, before the
    /// future: the route is called as soon as it is polled ready, with no copy of it kept
    /// for later, and a refused request costs no handler future.
    fn call(&mut self, request: Request) -> Self::Future {
        let started = Instant::now();
        let method = static_method(request.method());
        let has_body = carries_body(&request);
        let admitted = Place::take(&self.edge)
            .ok_or_else(|| {
                problem_response(
                    StatusCode::SERVICE_UNAVAILABLE,
                    "the service is at capacity; retry shortly".into(),
                    None,
                )
            })
            .and_then(|place| {
                auth::admit(&self.edge.app, self.edge.route, &request).map(|()| place)
            });
        let place = match admitted {
            Ok(place) => place,
            Err(response) => {
                let response = close_if_unread(response, has_body);
                count_answer(&self.edge, method, &response, started);
                return Box::pin(std::future::ready(Ok(response)));
            }
        };
        let handled = self.inner.call(request);
        // `None` for a timeout too long to represent: no deadline, rather than a panic.
        let deadline = started.checked_add(self.edge.limits.request_timeout);
        Box::pin(async move {
            let response = match within(deadline, handled).await {
                Some(Ok(response)) => response,
                Some(Err(never)) => match never {},
                None => problem_response(
                    StatusCode::SERVICE_UNAVAILABLE,
                    "the request took too long; retry shortly".into(),
                    None,
                ),
            };
            let response = close_if_unread(response, has_body);
            count_answer(&place.0, method, &response, started);
            Ok(response)
        })
    }
}

/// Whether the request has a body to read (a length above 0, or chunks).
pub fn carries_body(request: &Request) -> bool {
    let headers = request.headers();
    headers.contains_key(header::TRANSFER_ENCODING)
        || headers
            .get(header::CONTENT_LENGTH)
            .is_some_and(|v| v.as_bytes() != b"0")
}

/// A refusal that may leave the request's body unread, on a request that carries one,
/// ends that connection and says so. Left open, the unread body would be read as the next
/// request; hyper closes such a connection instead, and without `Connection: close` a
/// client reusing it fails on its next request.
pub fn close_if_unread(mut response: Response, has_body: bool) -> Response {
    // 404, 405 and a bad path id (422) are answered before any body is read too.
    let refused_early = matches!(
        response.status().as_u16(),
        401 | 403 | 404 | 405 | 413 | 415 | 422 | 429 | 503
    );
    if has_body && refused_early {
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    response
}

/// A request's place under the concurrency limit, given back when it is answered or dropped.
struct Place(Arc<Edge>);

impl Place {
    fn take(edge: &Arc<Edge>) -> Option<Self> {
        edge.limits.enter().then(|| Self(Arc::clone(edge)))
    }
}

impl Drop for Place {
    fn drop(&mut self) {
        self.0.limits.leave();
    }
}

/// Counts and times an answer of the guard's route: into the route's usual series when it
/// is one, else into the series it looks up (held as the usual one if it is the route's
/// first success).
fn count_answer(edge: &Edge, method: &'static str, response: &Response, started: Instant) {
    let status = response.status().as_u16();
    let elapsed = started.elapsed();
    match edge.usual.get() {
        Some(usual) if usual.method == method && usual.status == status => {
            usual.series.observe(elapsed);
        }
        usual => {
            let series = edge.app.metrics.request_series(method, edge.route, status);
            series.observe(elapsed);
            if usual.is_none() && response.status().is_success() {
                // Another thread may have set it first; either series is the same one.
                let _ = edge.usual.set(Usual {
                    method,
                    status,
                    series,
                });
            }
        }
    }
    log(method, edge.route, status, elapsed);
}

/// The output of `work`, unless `deadline` (if any) passes first.
///
/// Most requests are answered on their first poll (the body arrives with the head), and a
/// tokio timer takes the runtime's one timer lock when it is dropped, registered or not: one
/// more lock both request threads took for every request. So the timer is only set for
/// work that has to wait.
async fn within<F: Future>(deadline: Option<Instant>, work: F) -> Option<F::Output> {
    let mut work = std::pin::pin!(work);
    match std::future::poll_fn(|cx| Poll::Ready(work.as_mut().poll(cx))).await {
        Poll::Ready(output) => Some(output),
        Poll::Pending => match deadline {
            Some(deadline) => tokio::time::timeout_at(deadline.into(), work).await.ok(),
            None => Some(work.await),
        },
    }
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
    log(method, route, status, elapsed);
}

fn log(method: &'static str, route: &'static str, status: u16, elapsed: Duration) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_run_out_at_the_limit_and_come_back_when_given_back() {
        let limits = Limits {
            in_flight: AtomicUsize::new(0),
            max_concurrent: 2,
            request_timeout: Duration::from_secs(1),
        };
        assert!(limits.enter() && limits.enter());
        assert!(!limits.enter(), "a third request is shed");
        assert_eq!(
            limits.in_flight.load(Ordering::Relaxed),
            2,
            "a shed request holds none"
        );
        limits.leave();
        assert!(limits.enter(), "a freed place is taken again");
        assert_eq!(limits.in_flight.load(Ordering::Relaxed), 2);
    }

    #[tokio::test(start_paused = true)]
    async fn work_ready_at_once_is_answered_even_past_its_deadline() {
        let past = Instant::now() - Duration::from_secs(5);
        assert_eq!(within(Some(past), async { 7 }).await, Some(7));
    }

    #[tokio::test(start_paused = true)]
    async fn waiting_work_ends_at_its_deadline_and_not_before() {
        let deadline = Instant::now() + Duration::from_secs(2);
        let slow = async {
            tokio::time::sleep(Duration::from_secs(1)).await;
            "done"
        };
        assert_eq!(within(Some(deadline), slow).await, Some("done"));
        let stalled = std::future::pending::<()>();
        let before = tokio::time::Instant::now();
        assert_eq!(within(Some(deadline), stalled).await, None);
        let waited = tokio::time::Instant::now() - before;
        // Only what was left of the 2 s (tokio's timer rounds up to the next millisecond).
        assert!(
            (Duration::from_secs(1)..Duration::from_millis(1010)).contains(&waited),
            "waited {waited:?}"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn a_timeout_too_long_to_represent_means_no_deadline() {
        let never = Instant::now().checked_add(Duration::MAX);
        assert_eq!(
            never, None,
            "the guard's deadline for --request-timeout-secs u64::MAX"
        );
        let slow = async {
            tokio::time::sleep(Duration::from_secs(3600)).await;
            "done"
        };
        assert_eq!(within(never, slow).await, Some("done"));
    }
}

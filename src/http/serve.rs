//! The HTTP/1.1 server in front of the router: accepting connections with the limits that
//! keep slow, idle or too many clients from holding the service.
//!
//! - A connection past `max_connections` is closed at once, before anything is read; the
//!   cap stays below the process's file limit, so the database and the logs keep theirs.
//! - A request's head must arrive within `header_read_timeout` of its first byte; a
//!   kept-alive connection may wait `keep_alive_timeout` for its next request's first byte.
//!   Either way a connection that overstays is closed. (hyper's own header timeout counts
//!   from the end of the previous answer, so it cannot tell the two apart.) A body that
//!   trickles in is the request timeout's: the edge answers `503` and closes.
//! - When `accept` fails for want of resources (`EMFILE`, say), the listener pauses, from
//!   10 ms doubling to a second, instead of spinning, and resumes once a descriptor is free.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::TokioIo;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::Service;

/// The limits on connections.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// Longest from a request's first byte to the end of its head.
    pub header_read_timeout: Duration,
    /// Longest a kept-alive connection waits for its next request.
    pub keep_alive_timeout: Duration,
    /// Most connections open at once.
    pub max_connections: usize,
}

/// Descriptors kept for everything but connections: the database's files and connections,
/// the listener, the logs, a backup or the CLI beside the server.
pub const RESERVED_FILES: usize = 64;

/// The default cap on connections: the process's file limit less [`RESERVED_FILES`] and
/// three descriptors (the database, its WAL and its index) for each of the `db_connections`.
pub fn default_max_connections(db_connections: usize) -> usize {
    let limit = rustix::process::getrlimit(rustix::process::Resource::Nofile)
        .current
        .map_or(usize::MAX, |n| usize::try_from(n).unwrap_or(usize::MAX));
    limit
        .saturating_sub(RESERVED_FILES)
        .saturating_sub(db_connections.saturating_mul(3))
        .max(1)
}

/// Serves `router` on `listener` until `shutdown`; then stops accepting, lets every
/// connection finish its request in progress, and returns once all are closed.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    shutdown: CancellationToken,
) {
    // An unlimited file limit would ask for more places than a semaphore holds.
    let open = Arc::new(Semaphore::new(
        limits.max_connections.min(Semaphore::MAX_PERMITS),
    ));
    let connections = TaskTracker::new();
    let mut pause = Pause::default();
    let mut refused = Throttled::default();
    loop {
        let accepted = tokio::select! {
            () = shutdown.cancelled() => break,
            accepted = listener.accept() => accepted,
        };
        let stream = match accepted {
            Ok((stream, _)) => {
                pause.reset();
                stream
            }
            Err(e) => {
                let wait = pause.next();
                if refused.due() {
                    tracing::warn!(error = %e, pause_ms = wait.as_millis() as u64, "accept failed; pausing the listener");
                }
                tokio::select! {
                    () = shutdown.cancelled() => break,
                    () = tokio::time::sleep(wait) => continue,
                }
            }
        };
        let Ok(place) = Arc::clone(&open).try_acquire_owned() else {
            if refused.due() {
                tracing::warn!(
                    max_connections = limits.max_connections,
                    "connection refused: at the connection cap"
                );
            }
            drop(stream);
            continue;
        };

        let (router, shutdown) = (router.clone(), shutdown.clone());
        connections.spawn(async move {
            connection(stream, router, limits, shutdown).await;
            drop(place);
        });
    }
    connections.close();
    connections.wait().await;
}

/// Serves one connection until it closes, overstays a timeout, or shutdown has let its
/// request in progress finish.
async fn connection(
    stream: TcpStream,
    router: Router,
    limits: ConnectionLimits,
    shutdown: CancellationToken,
) {
    let activity = Arc::new(Activity::new());
    let io = TokioIo::new(Watched {
        inner: stream,
        activity: Arc::clone(&activity),
    });
    let in_service = Arc::clone(&activity);
    let service = hyper::service::service_fn(move |request: hyper::Request<Incoming>| {
        in_service.set(Phase::Busy);
        let answered = router.clone().call(request.map(axum::body::Body::new));
        let activity = Arc::clone(&in_service);
        async move {
            let response = answered.await;
            activity.set(Phase::Idle);
            response
        }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    // No hyper timer: its header timeout cannot tell a slow head from an idle connection,
    // and the watchdog below times both.
    builder.header_read_timeout(None);
    let conn = builder.serve_connection(io, service);
    tokio::pin!(conn);
    // One timer for the connection's life, reset only when it fires: a timer made for each
    // wake of the connection would cost more than the requests. It never sleeps past the
    // header-read timeout, so a head that begins while it sleeps is seen in time to be cut
    // at its own deadline.
    let watchdog = tokio::time::sleep(limits.header_read_timeout);
    tokio::pin!(watchdog);
    let mut draining = false;
    loop {
        tokio::select! {
            served = conn.as_mut() => {
                if let Err(e) = served {
                    tracing::debug!(error = %e, "connection ended with an error");
                }
                return;
            }
            () = shutdown.cancelled(), if !draining => {
                conn.as_mut().graceful_shutdown();
                draining = true;
            }
            () = &mut watchdog => {
                let now = Instant::now();
                let due = activity.deadline(&limits);
                if due.is_some_and(|d| d <= now) {
                    tracing::debug!(phase = ?activity.phase(), "connection closed: it overstayed");
                    return;
                }
                let cap = now + limits.header_read_timeout;
                watchdog.as_mut().reset(due.map_or(cap, |d| d.min(cap)));
            }
        }
    }
}

/// What a connection is doing, for its timeouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Waiting for a request's first byte (a new connection, or between requests).
    Idle = 0,
    /// A request's head has begun to arrive.
    ReadingHead = 1,
    /// A request is with the router.
    Busy = 2,
}

/// A connection's phase and since when, shared by its reads, its service and its task.
struct Activity {
    phase: AtomicU8,
    /// When the phase began, ms after `origin`.
    since_ms: AtomicU64,
    origin: Instant,
}

impl Activity {
    /// A new connection is timed as a begun head: a client that connects and sends nothing
    /// holds a place no longer than one that sends half a head.
    fn new() -> Self {
        Self {
            phase: AtomicU8::new(Phase::ReadingHead as u8),
            since_ms: AtomicU64::new(0),
            origin: Instant::now(),
        }
    }

    fn phase(&self) -> Phase {
        match self.phase.load(Ordering::Relaxed) {
            0 => Phase::Idle,
            1 => Phase::ReadingHead,
            _ => Phase::Busy,
        }
    }

    fn set(&self, phase: Phase) {
        // A busy connection has no deadline, so no clock to read.
        if phase != Phase::Busy {
            let ms = u64::try_from(self.origin.elapsed().as_millis()).unwrap_or(u64::MAX);
            self.since_ms.store(ms, Ordering::Relaxed);
        }
        self.phase.store(phase as u8, Ordering::Relaxed);
    }

    /// When the connection overstays its current phase; `None` while it is busy.
    fn deadline(&self, limits: &ConnectionLimits) -> Option<Instant> {
        let allowed = match self.phase() {
            Phase::Idle => limits.keep_alive_timeout,
            Phase::ReadingHead => limits.header_read_timeout,
            Phase::Busy => return None,
        };
        let since = self.origin + Duration::from_millis(self.since_ms.load(Ordering::Relaxed));
        since.checked_add(allowed)
    }
}

/// The connection's socket, noting when an idle connection's next request begins.
struct Watched {
    inner: TcpStream,
    activity: Arc<Activity>,
}

impl AsyncRead for Watched {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let read = Pin::new(&mut self.inner).poll_read(cx, buf);
        if buf.filled().len() > before && self.activity.phase() == Phase::Idle {
            self.activity.set(Phase::ReadingHead);
        }
        read
    }
}

impl AsyncWrite for Watched {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, data)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, data)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// The listener's pause after a failed accept: 10 ms, doubling up to a second.
#[derive(Default)]
struct Pause(u32);

impl Pause {
    fn next(&mut self) -> Duration {
        let wait = Duration::from_millis(10u64 << self.0.min(7)).min(Duration::from_secs(1));
        self.0 = self.0.saturating_add(1);
        wait
    }

    fn reset(&mut self) {
        self.0 = 0;
    }
}

/// At most one warning a second, however many refusals.
#[derive(Default)]
struct Throttled(Option<Instant>);

impl Throttled {
    fn due(&mut self) -> bool {
        let now = Instant::now();
        let due = self
            .0
            .is_none_or(|last| now.duration_since(last) >= Duration::from_secs(1));
        if due {
            self.0 = Some(now);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_listener_pauses_longer_after_each_failure_up_to_a_second() {
        let mut pause = Pause::default();
        let waits: Vec<u64> = (0..9).map(|_| pause.next().as_millis() as u64).collect();
        assert_eq!(waits, [10, 20, 40, 80, 160, 320, 640, 1000, 1000]);
        pause.reset();
        assert_eq!(pause.next(), Duration::from_millis(10));
    }

    #[test]
    fn a_connection_is_timed_by_its_phase() {
        let limits = ConnectionLimits {
            header_read_timeout: Duration::from_secs(10),
            keep_alive_timeout: Duration::from_secs(60),
            max_connections: 1,
        };
        let activity = Activity::new();
        let fresh = activity.deadline(&limits).unwrap();
        activity.set(Phase::Idle);
        let idle = activity.deadline(&limits).unwrap();
        activity.set(Phase::ReadingHead);
        let head = activity.deadline(&limits).unwrap();
        assert!(fresh < idle, "a new connection is due as a begun head");
        assert!(head < idle, "a begun head is due sooner than an idle wait");
        activity.set(Phase::Busy);
        assert_eq!(activity.deadline(&limits), None);
    }
}

//! Group commit: one task owns the only writing connection, takes every write request that is
//! waiting, runs them in one transaction, commits once, and only then answers each request.
//!
//! One writer means no "database is locked" between our own writers; one commit per batch
//! means one fsync per batch, however many requests it carries. A batch stays open a little
//! while writes keep arriving ([`CommitWindow`]), so a steady stream shares commits too.

use std::sync::Arc;
use std::time::Duration;

use sqlx::{Connection, SqliteConnection};
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::{feedback_batch, tokens, writes};
use crate::domain::ids::UserId;
use crate::store::types::UserImport;
use crate::store::types::{
    Appended, GateRecord, GateRecorded, NewDemonstration, NewFeedback, NewToken, PopulationRecord,
    StoredDemonstration, StoredFeedback, TokenRecord,
};
use crate::store::{Change, ChangeSink, StoreError};

/// A write request.
pub enum Op {
    /// Append feedback.
    Feedback(Box<NewFeedback>),
    /// Append a demonstration.
    Demonstration(Box<NewDemonstration>),
    /// Erase a user.
    Erase(UserId),
    /// Record a gate run.
    Gate(Box<GateRecord>),
    /// Move the retrain watermark up.
    Watermark(i64),
    /// Record a population candidate.
    Population(Box<PopulationRecord>),
    /// Create (if needed) and read the decision secret.
    Secret(Vec<u8>),
    /// Store an API token.
    CreateToken(Box<NewToken>),
    /// Revoke an API token.
    RevokeToken(String),
    /// Import a user's events and model.
    Import(Box<UserImport>),
}

/// A write's result.
pub enum Done {
    /// See [`Op::Feedback`].
    Feedback(Appended<StoredFeedback>),
    /// See [`Op::Demonstration`].
    Demonstration(Appended<StoredDemonstration>),
    /// See [`Op::Erase`].
    Erased(bool),
    /// See [`Op::Gate`].
    Gate(GateRecorded),
    /// See [`Op::Watermark`] and [`Op::Import`].
    Unit,
    /// See [`Op::Population`].
    Population(i64),
    /// See [`Op::Secret`].
    Secret(Vec<u8>),
    /// See [`Op::CreateToken`].
    Token(TokenRecord),
    /// See [`Op::RevokeToken`].
    Revoked(bool),
}

/// A queued request and where to send its result.
pub struct Request {
    op: Op,
    reply: oneshot::Sender<Result<Done, StoreError>>,
}

/// The sending side, held by the store.
#[derive(Clone)]
pub struct WriterHandle {
    tx: mpsc::Sender<Request>,
}

impl WriterHandle {
    /// Queues `op` and waits until its batch has committed.
    pub async fn submit(&self, op: Op) -> Result<Done, StoreError> {
        let (reply, answer) = oneshot::channel();
        self.tx
            .send(Request { op, reply })
            .await
            .map_err(|_| StoreError::Closed)?;
        answer.await.map_err(|_| StoreError::Closed)?
    }
}

/// Starts the writer on `conn`; it runs until every [`WriterHandle`] is dropped, committing
/// what is queued before it stops.
///
/// The writer runs on a runtime of its own thread: a batch awaits the database many times,
/// and on the shared runtime each of those wake-ups would queue behind every connection's
/// task, so under load the commit rate would fall with the number of clients.
pub fn spawn(
    conn: SqliteConnection,
    sink: Arc<dyn ChangeSink>,
    max_batch: usize,
    window: CommitWindow,
    on_batch: Arc<dyn Fn(usize) + Send + Sync>,
) -> (WriterHandle, tokio::task::JoinHandle<()>) {
    let (tx, rx) = mpsc::channel(max_batch * 4);
    let task = tokio::task::spawn_blocking(move || {
        match tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            Ok(runtime) => runtime.block_on(run(conn, rx, sink, max_batch, window, on_batch)),
            Err(e) => tracing::error!(error = %e, "cannot start the writer's runtime"),
        }
    });
    (WriterHandle { tx }, task)
}

async fn run(
    mut conn: SqliteConnection,
    mut rx: mpsc::Receiver<Request>,
    sink: Arc<dyn ChangeSink>,
    max_batch: usize,
    window: CommitWindow,
    on_batch: Arc<dyn Fn(usize) + Send + Sync>,
) {
    let mut batch = Vec::with_capacity(max_batch);
    let mut last_commit_start = Instant::now();
    let mut closed_loop = None;
    while rx.recv_many(&mut batch, max_batch).await > 0 {
        let since = Since {
            last_commit_start,
            closed_loop,
        };
        gather(&mut rx, &mut batch, max_batch, &window, since).await;
        last_commit_start = Instant::now();
        on_batch(batch.len());
        let committed = commit_batch(&mut conn, &mut batch).await;
        // No write arrived while the batch committed: its writers may be all there are.
        closed_loop = rx.is_empty().then_some(batch.len());
        match committed {
            Ok(results) => {
                for (request, (done, changes)) in batch.drain(..).zip(results) {
                    for change in &changes {
                        sink.apply(change);
                    }
                    let _ = request.reply.send(Ok(done));
                }
            }
            Err(e) => {
                tracing::error!(error = %e, batch.size = batch.len(), "write batch failed; rolled back");
                for request in batch.drain(..) {
                    let _ = request
                        .reply
                        .send(Err(StoreError::Unavailable(e.to_string())));
                }
            }
        }
    }
    let _ = conn.close().await;
}

/// When the writer closes a batch and commits it. Every commit costs an fsync and the
/// kernel's work behind it, whatever the batch's size, and beside decision load that work
/// takes the decisions' cores: a stream of writes that each paid for a commit of their own
/// would cost the most. So a batch stays open while writes keep coming, and closes at the
/// first of: it holds `enough` writes; no write arrived for `quiet`; `longest` has passed
/// since the previous commit started. Short of `enough`, it never closes sooner than
/// `spacing` after that start.
///
/// A busy writer, whose commits take longer than `longest`, never waits, and neither does a
/// write after a quiet spell. Clients that wait for their answer before they write again (a
/// closed loop) are told apart from a stream by what happens while their batch commits: no
/// one else writes. When all of them are back the batch closes (at the spacing), and
/// `enough` of them at once. PostgreSQL's `commit_delay` with `commit_siblings` is the same
/// idea.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommitWindow {
    /// The least time from one commit's start to the next one's.
    pub spacing: Duration,
    /// A batch this large closes at once.
    pub enough: usize,
    /// A gap between arrivals this long closes the batch.
    pub quiet: Duration,
    /// The most time from one commit's start to the next one's, unless the commit itself
    /// took longer.
    pub longest: Duration,
}

impl CommitWindow {
    /// Measured beside full decision load with a steady 2 000 feedback events/s (`perf.sh
    /// mixed`) and with closed loops of 1 to 64 clients: see `benches/load/NOTES.md`.
    const SPACING: Duration = Duration::from_millis(2);
    const ENOUGH: usize = 16;
    /// tokio's timers tick in whole milliseconds, so this is 1–2 ms in practice.
    const QUIET: Duration = Duration::from_millis(1);

    /// The window whose batches wait at most `longest` after the previous commit's start;
    /// zero commits as soon as the writer is free.
    pub fn new(longest: Duration) -> Self {
        Self {
            spacing: Self::SPACING.min(longest),
            enough: Self::ENOUGH,
            quiet: Self::QUIET.min(longest),
            longest,
        }
    }

    /// When a batch of `len` writes closes, the latest having arrived at `last_arrival`;
    /// `None` when it closes now.
    pub fn closes_at(&self, len: usize, since: Since, last_arrival: Instant) -> Option<Instant> {
        if len >= self.enough {
            return None;
        }
        let earliest = since.last_commit_start + self.spacing;
        if since.closed_loop.is_some_and(|writers| len >= writers) {
            return Some(earliest);
        }
        let latest = (since.last_commit_start + self.longest).max(earliest);
        Some((last_arrival + self.quiet).clamp(earliest, latest))
    }
}

/// What the writer knows of the commit before the batch it gathers.
#[derive(Debug, Clone, Copy)]
pub struct Since {
    /// When it started.
    pub last_commit_start: Instant,
    /// How many writes it answered, when no other write arrived while it ran.
    pub closed_loop: Option<usize>,
}

/// Adds the writes that arrive before the batch closes to `batch`, up to `max_batch`.
async fn gather(
    rx: &mut mpsc::Receiver<Request>,
    batch: &mut Vec<Request>,
    max_batch: usize,
    window: &CommitWindow,
    since: Since,
) {
    let mut last_arrival = Instant::now();
    while batch.len() < max_batch {
        let Some(close) = window.closes_at(batch.len(), since, last_arrival) else {
            return;
        };
        if Instant::now() >= close {
            return;
        }
        let room = max_batch - batch.len();
        match tokio::time::timeout_at(close, rx.recv_many(batch, room)).await {
            Ok(0) | Err(_) => return,
            Ok(_) => last_arrival = Instant::now(),
        }
    }
}

type Applied = (Done, Vec<Change>);

/// Runs the batch in one transaction. The feedback appends go first, as one run, whatever
/// their place in the queue: they are concurrent requests, so any order among them and the
/// other operations is one a client could have seen, and one run costs one round trip to
/// SQLite's thread however many appends it carries. Each round trip waits for that thread to
/// be scheduled, so the transaction's BEGIN and COMMIT ride along in the run's script.
async fn commit_batch(
    conn: &mut SqliteConnection,
    batch: &mut [Request],
) -> Result<Vec<Applied>, StoreError> {
    let result = apply_batch(conn, batch).await;
    if result.is_err() {
        // The transaction may be open or already rolled back by SQLite; both end here.
        let _ = sqlx::query("ROLLBACK").execute(&mut *conn).await;
    }
    result
}

async fn apply_batch(
    conn: &mut SqliteConnection,
    batch: &mut [Request],
) -> Result<Vec<Applied>, StoreError> {
    let (feedback, others): (Vec<usize>, Vec<usize>) =
        (0..batch.len()).partition(|&i| matches!(batch[i].op, Op::Feedback(_)));
    let mut results: Vec<Option<Applied>> = Vec::new();
    results.resize_with(batch.len(), || None);
    // With nothing after it, the feedback run's own script commits.
    let committed = !feedback.is_empty() && others.is_empty();
    if feedback.is_empty() {
        sqlx::query("BEGIN IMMEDIATE").execute(&mut *conn).await?;
    } else {
        let run: Vec<&NewFeedback> = feedback
            .iter()
            .filter_map(|&i| match &batch[i].op {
                Op::Feedback(f) => Some(&**f),
                _ => None,
            })
            .collect();
        let outcomes = feedback_batch::append_run(conn, &run, committed).await?;
        for (&i, outcome) in feedback.iter().zip(outcomes) {
            results[i] = Some((Done::Feedback(outcome), Vec::new()));
        }
    }
    for &i in &others {
        results[i] = Some(apply(conn, &batch[i].op).await?);
    }
    if !committed {
        sqlx::query("COMMIT").execute(&mut *conn).await?;
    }
    results
        .into_iter()
        .map(|r| r.ok_or_else(|| StoreError::Corrupt("a write in the batch got no result".into())))
        .collect()
}

fn unexpected_feedback() -> StoreError {
    StoreError::Corrupt("a feedback append reached the single-operation path".into())
}

async fn apply(conn: &mut SqliteConnection, op: &Op) -> Result<Applied, StoreError> {
    Ok(match op {
        // Feedback appends are taken in runs by `commit_batch`.
        Op::Feedback(_) => return Err(unexpected_feedback()),
        Op::Demonstration(d) => {
            let (outcome, changes) = writes::append_demonstration(conn, d).await?;
            (Done::Demonstration(outcome), changes)
        }
        Op::Erase(user) => {
            let (erased, changes) = writes::erase_user(conn, user).await?;
            (Done::Erased(erased), changes)
        }
        Op::Gate(record) => {
            let (recorded, changes) = writes::record_gate(conn, record).await?;
            (Done::Gate(recorded), changes)
        }
        Op::Watermark(seq) => {
            writes::advance_watermark(conn, *seq).await?;
            (Done::Unit, Vec::new())
        }
        Op::Population(record) => {
            let (version, changes) = writes::record_population(conn, record).await?;
            (Done::Population(version), changes)
        }
        Op::Secret(fresh) => (
            Done::Secret(writes::decision_secret(conn, fresh).await?),
            Vec::new(),
        ),
        Op::CreateToken(t) => (Done::Token(tokens::create(conn, t).await?), Vec::new()),
        Op::Import(u) => (Done::Unit, writes::import_user(conn, u).await?),
        Op::RevokeToken(id) => {
            let now = crate::domain::timestamp::Timestamp::now();
            (
                Done::Revoked(tokens::revoke(conn, id, &now).await?),
                Vec::new(),
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn after(start: Instant) -> Since {
        Since {
            last_commit_start: start,
            closed_loop: None,
        }
    }

    #[test]
    fn a_batch_closes_when_enough_quiet_or_the_longest_wait_is_reached() {
        let w = CommitWindow::new(ms(10));
        let start = Instant::now();
        let since = after(start);
        // Enough writes: at once.
        assert_eq!(w.closes_at(w.enough, since, start + ms(1)), None);
        // Writes that keep arriving keep it open one quiet gap past the latest…
        assert_eq!(
            w.closes_at(3, since, start + ms(4)),
            Some(start + ms(4) + w.quiet)
        );
        // …but not sooner than the spacing after the previous commit's start…
        assert_eq!(w.closes_at(1, since, start), Some(start + w.spacing));
        // …nor later than the longest wait.
        assert_eq!(
            w.closes_at(3, since, start + ms(9) + ms(1) / 2),
            Some(start + ms(10))
        );
        // A write after a quiet spell: the close is already past.
        let close = w.closes_at(1, since, start + ms(1000));
        assert!(close.is_some_and(|c| c < start + ms(1000)));
    }

    #[test]
    fn a_closed_loop_closes_at_the_spacing_once_all_its_writers_are_back() {
        let w = CommitWindow::new(ms(10));
        let start = Instant::now();
        let since = Since {
            last_commit_start: start,
            closed_loop: Some(3),
        };
        assert_eq!(w.closes_at(3, since, start), Some(start + w.spacing));
        // One is still missing: the quiet gap applies.
        assert_eq!(
            w.closes_at(2, since, start + ms(3)),
            Some(start + ms(3) + w.quiet)
        );
    }

    #[test]
    fn no_wait_commits_as_soon_as_the_writer_is_free() {
        let w = CommitWindow::new(Duration::ZERO);
        let start = Instant::now();
        assert_eq!(w.closes_at(1, after(start), start), Some(start));
        assert_eq!(w.spacing, Duration::ZERO);
        assert_eq!(w.quiet, Duration::ZERO);
    }

    fn request() -> Request {
        let (reply, _answer) = oneshot::channel();
        Request {
            op: Op::RevokeToken("t".into()),
            reply,
        }
    }

    /// Gathers after a first write (already received), the previous commit having just
    /// started and having had company.
    async fn gathered(rx: &mut mpsc::Receiver<Request>, window: CommitWindow) -> (usize, Duration) {
        let started = Instant::now();
        let mut batch = vec![request()];
        gather(rx, &mut batch, 512, &window, after(started)).await;
        (batch.len(), started.elapsed())
    }

    /// Gathers as [`gathered`] does while a write arrives every `every`. Paused time moves in
    /// tokio's whole-millisecond ticks, so the tests keep every gap at one or more of them.
    async fn gathered_from_stream(every: Duration, window: CommitWindow) -> (usize, Duration) {
        let (tx, mut rx) = mpsc::channel(64);
        let writes = tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                if tx.send(request()).await.is_err() {
                    return;
                }
            }
        });
        let gathered = gathered(&mut rx, window).await;
        writes.abort();
        gathered
    }

    #[tokio::test(start_paused = true)]
    async fn a_steady_stream_shares_a_commit_until_enough_writes_are_in() {
        let window = CommitWindow {
            quiet: ms(3),
            longest: ms(40),
            ..CommitWindow::new(ms(10))
        };
        let (len, waited) = gathered_from_stream(ms(1), window).await;
        assert_eq!(len, window.enough);
        assert!(waited < ms(20), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_few_clients_in_a_closed_loop_wait_one_quiet_gap_only() {
        let (tx, mut rx) = mpsc::channel(64);
        for _ in 0..3 {
            tx.send(request()).await.ok();
        }
        let window = CommitWindow::new(ms(10));
        let (len, waited) = gathered(&mut rx, window).await;
        assert_eq!(len, 4);
        // The spacing (2 ms) is the longer of it and one quiet gap after the last arrival.
        assert!(waited >= window.spacing && waited < ms(4), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_slow_stream_commits_at_the_longest_wait() {
        let window = CommitWindow {
            quiet: ms(3),
            ..CommitWindow::new(ms(10))
        };
        // Never quiet for a gap, never enough before the longest wait.
        let (len, waited) = gathered_from_stream(ms(2), window).await;
        assert!(len > 3 && len < window.enough, "{len}");
        assert!(waited >= ms(10) && waited < ms(12), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn writes_after_a_quiet_gap_are_left_for_the_next_batch() {
        let window = CommitWindow::new(ms(10));
        // Only the first write is in when the batch closes (the spacing after its start).
        let (len, waited) = gathered_from_stream(ms(5), window).await;
        assert_eq!(len, 1);
        assert!(waited >= window.spacing && waited < ms(5), "{waited:?}");
    }
}

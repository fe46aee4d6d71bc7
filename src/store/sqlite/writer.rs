//! Group commit: one task owns the only writing connection, takes every write request that is
//! waiting, runs them in one transaction, commits once, and only then answers each request.
//!
//! One writer means no "database is locked" between our own writers; one commit per batch
//! means one fsync per batch, however many requests it carries. Commits start at least
//! [`COMMIT_SPACING`] apart, so a steady trickle of writes shares commits too.

use std::sync::Arc;

use sqlx::{Connection, SqliteConnection};
use tokio::sync::{mpsc, oneshot};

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
    /// Append feedback and mark the user.
    Feedback(Box<NewFeedback>),
    /// Append a demonstration.
    Demonstration(Box<NewDemonstration>),
    /// Erase a user.
    Erase(UserId),
    /// Record a gate run.
    Gate(Box<GateRecord>),
    /// Record a failed retrain.
    Failure {
        /// The user.
        user: UserId,
        /// Their incarnation at claim time.
        incarnation: i64,
        /// What went wrong.
        error: String,
        /// When to retry, ms.
        retry_at_ms: i64,
    },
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
    /// See [`Op::Failure`].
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
    on_batch: Arc<dyn Fn(usize) + Send + Sync>,
) -> (WriterHandle, tokio::task::JoinHandle<()>) {
    let (tx, rx) = mpsc::channel(max_batch * 4);
    let task = tokio::task::spawn_blocking(move || {
        match tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            Ok(runtime) => runtime.block_on(run(conn, rx, sink, max_batch, on_batch)),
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
    on_batch: Arc<dyn Fn(usize) + Send + Sync>,
) {
    let mut batch = Vec::with_capacity(max_batch);
    let mut last_commit_start = tokio::time::Instant::now();
    while rx.recv_many(&mut batch, max_batch).await > 0 {
        gather_until(
            &mut rx,
            &mut batch,
            max_batch,
            last_commit_start + COMMIT_SPACING,
        )
        .await;
        last_commit_start = tokio::time::Instant::now();
        on_batch(batch.len());
        match commit_batch(&mut conn, &mut batch).await {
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

/// The least time from one commit's start to the next one's, unless a batch fills first.
/// Every commit costs an fsync and the kernel's work behind it, whatever the batch's size;
/// writes that trickle in (a steady feedback stream) would otherwise each pay for one. A
/// commit that took longer than this (the writer is busy) or a write after a quiet spell
/// waits for nothing. PostgreSQL's `commit_delay` is the same idea, timed from the arrival.
///
/// Measured: beside full decision load with a steady 2 000 feedback events/s (`perf.sh
/// mixed`), decisions kept the same share as with the 1 ms wait from the first arrival that
/// this replaced (0.72–0.78× vs 0.76–0.78×), and 0.65–0.71× with no wait at all; 64 feedback
/// clients in a closed loop, whose commits take ≈5 ms, went 8 604 / 8 337 → 9 250 / 8 894
/// events/s, because they no longer wait at all.
const COMMIT_SPACING: std::time::Duration = std::time::Duration::from_millis(2);

/// Adds the writes that arrive before `deadline` to `batch`, up to `max_batch`.
async fn gather_until(
    rx: &mut mpsc::Receiver<Request>,
    batch: &mut Vec<Request>,
    max_batch: usize,
    deadline: tokio::time::Instant,
) {
    while batch.len() < max_batch && tokio::time::Instant::now() < deadline {
        let room = max_batch - batch.len();
        match tokio::time::timeout_at(deadline, rx.recv_many(batch, room)).await {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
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
        Op::Failure {
            user,
            incarnation,
            error,
            retry_at_ms,
        } => {
            writes::record_failure(conn, user, *incarnation, error, *retry_at_ms).await?;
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

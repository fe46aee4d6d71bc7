//! Group commit: one task owns the only writing connection, takes every write that is
//! waiting, runs them in one transaction, commits once, and only then answers each write.
//!
//! One writer means no "database is locked" between our own writers; one commit per batch
//! means one fsync per batch, however many writes it carries. A batch stays open a little
//! while writes keep arriving ([`CommitWindow`]), so a steady stream shares commits too.
//!
//! A write is a [`WriteJob`] with its own output type, and the reply channel a caller waits
//! on carries exactly that type: a job cannot be answered with another job's result.
//! Feedback appends are the exception in shape only: they are taken out of the batch and
//! appended as one run (`feedback/append.rs`), each still answered on a channel of its own
//! type.

use std::sync::Arc;

use async_trait::async_trait;
use sqlx::{Connection, SqliteConnection};
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::feedback::append;
use crate::store::commit_window::{CommitWindow, Since, gather};
use crate::store::error::During;
use crate::store::feedback::{NewFeedback, StoredFeedback};
use crate::store::{Appended, Change, ChangeSink, StoreError};

/// What a write returns: its output, and the changes the serving path must apply once the
/// batch has committed.
pub type Applied<T> = (T, Vec<Change>);

/// One write, run inside the batch's transaction after the writes queued before it in the
/// same batch (so it sees them). A database error aborts the whole batch.
#[async_trait]
pub trait WriteJob: Send + Sync + 'static {
    /// What the caller gets once the batch has committed.
    type Output: Send + 'static;
    /// What the write does, for errors: "recording a gate run".
    const OPERATION: &'static str;
    /// Runs the write on the writer's connection, inside the open transaction.
    async fn apply(&self, conn: &mut SqliteConnection)
    -> Result<Applied<Self::Output>, StoreError>;
}

/// A queued job with the channel its typed output goes back on, behind one object type so
/// that jobs of every kind share the queue.
#[async_trait]
trait Queued: Send {
    /// Runs the job and keeps its output until the batch's fate is known.
    async fn apply(&mut self, conn: &mut SqliteConnection) -> Result<Vec<Change>, StoreError>;
    /// The job's [`WriteJob::OPERATION`].
    fn operation(&self) -> &'static str;
    /// Sends the kept output (the batch committed) or the batch's error.
    fn answer(self: Box<Self>, batch: Result<(), Arc<StoreError>>);
}

struct Pending<J: WriteJob> {
    job: J,
    output: Option<J::Output>,
    reply: oneshot::Sender<Result<J::Output, StoreError>>,
}

#[async_trait]
impl<J: WriteJob> Queued for Pending<J> {
    async fn apply(&mut self, conn: &mut SqliteConnection) -> Result<Vec<Change>, StoreError> {
        let (output, changes) = self.job.apply(conn).await?;
        self.output = Some(output);
        Ok(changes)
    }

    fn operation(&self) -> &'static str {
        J::OPERATION
    }

    fn answer(self: Box<Self>, batch: Result<(), Arc<StoreError>>) {
        let result = match (batch, self.output) {
            (Ok(()), Some(output)) => Ok(output),
            (Ok(()), None) => Err(StoreError::corrupt("a committed write kept no result")),
            (Err(e), _) => Err(StoreError::Batch(e)),
        };
        let _ = self.reply.send(result);
    }
}

type FeedbackReply = oneshot::Sender<Result<Appended<StoredFeedback>, StoreError>>;

/// A queued write.
enum Request {
    /// A feedback append, taken into the batch's one run of appends.
    Feedback(Box<NewFeedback>, FeedbackReply),
    /// Any other write.
    Job(Box<dyn Queued>),
}

/// The sending side, held by the store.
#[derive(Clone)]
pub struct WriterHandle {
    tx: mpsc::Sender<Request>,
}

impl WriterHandle {
    /// Queues `job` and waits until its batch has committed.
    pub async fn submit<J: WriteJob>(&self, job: J) -> Result<J::Output, StoreError> {
        let (reply, answer) = oneshot::channel();
        let pending = Pending {
            job,
            output: None,
            reply,
        };
        self.send(Request::Job(Box::new(pending)), answer).await
    }

    /// Queues a feedback append and waits until its batch has committed.
    pub async fn append_feedback(
        &self,
        event: NewFeedback,
    ) -> Result<Appended<StoredFeedback>, StoreError> {
        let (reply, answer) = oneshot::channel();
        self.send(Request::Feedback(Box::new(event), reply), answer)
            .await
    }

    async fn send<T>(
        &self,
        request: Request,
        answer: oneshot::Receiver<Result<T, StoreError>>,
    ) -> Result<T, StoreError> {
        self.tx
            .send(request)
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
        let len = batch.len();
        let outcome = commit_batch(&mut conn, &mut batch).await;
        // No write arrived while the batch committed: its writers may be all there are.
        closed_loop = rx.is_empty().then_some(len);
        answer(batch.drain(..), outcome, sink.as_ref());
    }
    let _ = conn.close().await;
}

/// What a batch did: the feedback outcomes in queue order and each job's changes.
struct Outcome {
    feedback: Vec<Appended<StoredFeedback>>,
    changes: Vec<Vec<Change>>,
}

/// Answers every write of the batch in queue order; a job's changes reach the sink before
/// its answer, so a caller that is answered finds the change applied.
fn answer(
    batch: impl Iterator<Item = Request>,
    outcome: Result<Outcome, StoreError>,
    sink: &dyn ChangeSink,
) {
    match outcome {
        Ok(Outcome { feedback, changes }) => {
            let mut feedback = feedback.into_iter();
            let mut changes = changes.into_iter();
            for request in batch {
                match request {
                    Request::Feedback(_, reply) => {
                        let result = feedback.next().ok_or_else(|| {
                            StoreError::corrupt("a feedback append in the batch got no result")
                        });
                        let _ = reply.send(result);
                    }
                    Request::Job(job) => {
                        for change in changes.next().iter().flatten() {
                            sink.apply(change);
                        }
                        job.answer(Ok(()));
                    }
                }
            }
        }
        Err(e) => {
            tracing::error!(error = %e.chain(), "write batch failed; rolled back");
            let e = Arc::new(e);
            for request in batch {
                match request {
                    Request::Feedback(_, reply) => {
                        let _ = reply.send(Err(StoreError::Batch(Arc::clone(&e))));
                    }
                    Request::Job(job) => job.answer(Err(Arc::clone(&e))),
                }
            }
        }
    }
}

/// Runs the batch in one transaction. The feedback appends go first, as one run, whatever
/// their place in the queue: they are concurrent requests, so any order among them and the
/// other writes is one a client could have seen, and one run costs one round trip to
/// SQLite's thread however many appends it carries. Each round trip waits for that thread to
/// be scheduled, so the transaction's BEGIN and COMMIT ride along in the run's script.
async fn commit_batch(
    conn: &mut SqliteConnection,
    batch: &mut [Request],
) -> Result<Outcome, StoreError> {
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
) -> Result<Outcome, StoreError> {
    let run: Vec<&NewFeedback> = batch
        .iter()
        .filter_map(|r| match r {
            Request::Feedback(event, _) => Some(&**event),
            Request::Job(_) => None,
        })
        .collect();
    let jobs = batch.len() - run.len();
    // Feedback that redeems a decision is checked against erasures inside the transaction,
    // which then opens here, as it does for a batch without feedback; otherwise the run's
    // script opens it.
    let check_erasures = run.iter().any(|f| f.issued_ms.is_some());
    let begun = check_erasures || run.is_empty();
    if begun {
        sqlx::query("BEGIN IMMEDIATE")
            .execute(&mut *conn)
            .await
            .during("beginning a write batch")?;
    }
    let refused = if check_erasures {
        super::users::erased_since_issue(conn, &run)
            .await
            .during("checking erasures")?
    } else {
        vec![false; run.len()]
    };
    let kept: Vec<&NewFeedback> = run
        .iter()
        .zip(&refused)
        .filter(|(_, refused)| !**refused)
        .map(|(f, _)| *f)
        .collect();
    // With nothing after it, the feedback run's own script commits.
    let committed = !kept.is_empty() && jobs == 0;
    let appended = if kept.is_empty() {
        Vec::new()
    } else {
        append::append_run(conn, &kept, committed, begun)
            .await
            .during("appending feedback")?
    };
    let mut appended = appended.into_iter();
    let feedback = refused
        .iter()
        .map(|&refused| {
            if refused {
                Ok(Appended::Refused(
                    "decision_id was issued before the user was erased".into(),
                ))
            } else {
                appended
                    .next()
                    .ok_or_else(|| StoreError::corrupt("a feedback run answered too few events"))
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut changes = Vec::with_capacity(jobs);
    for request in batch.iter_mut() {
        if let Request::Job(job) = request {
            let operation = job.operation();
            let applied = job.apply(conn).await.during(operation)?;
            super::changes::log(conn, &applied)
                .await
                .during("logging a change")?;
            changes.push(applied);
        }
    }
    if !committed {
        sqlx::query("COMMIT")
            .execute(&mut *conn)
            .await
            .during("committing a write batch")?;
    }
    Ok(Outcome { feedback, changes })
}

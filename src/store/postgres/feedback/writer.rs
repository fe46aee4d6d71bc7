//! This process's group-commit writer for feedback: one task takes every append that is
//! waiting, appends them in one transaction, commits once, and only then answers each. A
//! batch stays open a little while appends keep arriving ([`CommitWindow`]), so a steady
//! stream shares commits. Several processes each run one; their transactions take the
//! append lock ([`APPEND_LOCK_KEY`]), so the log's seqs commit in order across them.

use std::sync::Arc;

use sqlx::PgConnection;
use sqlx::postgres::PgPool;
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::append;
use crate::store::commit_window::{CommitWindow, Since, gather};
use crate::store::error::During;
use crate::store::feedback::{NewFeedback, StoredFeedback};
use crate::store::postgres::{APPEND_LOCK_KEY, users};
use crate::store::{Appended, StoreError};

type Reply = oneshot::Sender<Result<Appended<StoredFeedback>, StoreError>>;

/// The sending side, held by the store.
#[derive(Clone)]
pub struct WriterHandle {
    tx: mpsc::Sender<(Box<NewFeedback>, Reply)>,
}

impl WriterHandle {
    /// Queues an append and waits until its batch has committed.
    pub async fn append(&self, event: NewFeedback) -> Result<Appended<StoredFeedback>, StoreError> {
        let (reply, answer) = oneshot::channel();
        self.tx
            .send((Box::new(event), reply))
            .await
            .map_err(|_| StoreError::Closed)?;
        answer.await.map_err(|_| StoreError::Closed)?
    }
}

/// Starts the writer on `pool`; it runs until every [`WriterHandle`] is dropped, committing
/// what is queued before it stops.
pub fn spawn(
    pool: PgPool,
    max_batch: usize,
    window: CommitWindow,
    on_batch: Arc<dyn Fn(usize) + Send + Sync>,
) -> (WriterHandle, tokio::task::JoinHandle<()>) {
    let (tx, rx) = mpsc::channel(max_batch * 4);
    let task = tokio::spawn(run(pool, rx, max_batch, window, on_batch));
    (WriterHandle { tx }, task)
}

async fn run(
    pool: PgPool,
    mut rx: mpsc::Receiver<(Box<NewFeedback>, Reply)>,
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
        let run: Vec<&NewFeedback> = batch.iter().map(|(f, _)| &**f).collect();
        let outcome = commit(&pool, &run).await;
        closed_loop = rx.is_empty().then_some(len);
        match outcome {
            Ok(outcomes) => {
                let mut outcomes = outcomes.into_iter();
                for (_, reply) in batch.drain(..) {
                    let result = outcomes.next().ok_or_else(|| {
                        StoreError::corrupt("a feedback append in the batch got no result")
                    });
                    let _ = reply.send(result);
                }
            }
            Err(e) => {
                tracing::error!(error = %e.chain(), "feedback batch failed; rolled back");
                let e = Arc::new(e);
                for (_, reply) in batch.drain(..) {
                    let _ = reply.send(Err(StoreError::Batch(Arc::clone(&e))));
                }
            }
        }
    }
}

/// Appends `run` in one transaction: the append lock, the erasure check for redeemed
/// decisions, then the users and the events in one statement. Dropping the transaction on an error rolls it back.
async fn commit(
    pool: &PgPool,
    run: &[&NewFeedback],
) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
    let mut tx = pool.begin().await.during("beginning a feedback batch")?;
    let outcomes = append_batch(&mut tx, run).await?;
    tx.commit().await.during("committing a feedback batch")?;
    Ok(outcomes)
}

async fn append_batch(
    conn: &mut PgConnection,
    run: &[&NewFeedback],
) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
    sqlx::query("SELECT pg_advisory_xact_lock($1)")
        .bind(APPEND_LOCK_KEY)
        .execute(&mut *conn)
        .await
        .during("taking the append lock")?;
    let refused = if run.iter().any(|f| f.issued_ms.is_some()) {
        users::erased_since_issue(conn, run)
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
    let mut appended = if kept.is_empty() {
        Vec::new()
    } else {
        append::append_run(conn, &kept)
            .await
            .during("appending feedback")?
    }
    .into_iter();
    refused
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
        .collect()
}

//! A store on a temporary file and a feedback event to put in it, for the unit tests of the
//! store and of the worker above it.

use std::sync::Arc;
use std::time::Duration;

use sqlx::Row;

use super::{SqliteSettings, SqliteStore};
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::{EventId, UserId};
use crate::domain::timestamp::Timestamp;
use crate::store::feedback::NewFeedback;
use crate::store::{Change, ChangeSink};

/// Changes are for the serving cache, which these tests do not have.
struct Ignore;

impl ChangeSink for Ignore {
    fn apply(&self, _: &Change) {}
}

/// `user`'s feedback event `id`, received at `received_ms`; its fingerprint follows the id.
pub fn event(user: &str, id: &str, received_ms: i64) -> NewFeedback {
    NewFeedback {
        user_id: UserId::parse(user).unwrap(),
        event_id: EventId::parse(id).unwrap(),
        decision_id: None,
        issued_ms: None,
        context: Context::new([50.0, 30.0, 90.0]).unwrap(),
        action: Action::LaneKeep,
        reward: Reward::Agree,
        propensity: 1.0,
        policy_source: None,
        model_version: None,
        occurred_at: Timestamp::from_unix_ms(received_ms),
        received_at: Timestamp::from_unix_ms(received_ms),
        fingerprint: [id.len() as u8; 32],
        legacy_fingerprints: Vec::new(),
    }
}

/// The store on `t.db` in `dir`.
pub async fn temp_store(dir: &tempfile::TempDir) -> (SqliteStore, tokio::task::JoinHandle<()>) {
    store_at(&format!("sqlite://{}", dir.path().join("t.db").display())).await
}

/// The store on the database at `url`, with the writer's settings the tests use.
pub async fn store_at(url: &str) -> (SqliteStore, tokio::task::JoinHandle<()>) {
    let settings = SqliteSettings {
        url: url.to_string(),
        max_batch: 64,
        readers: 2,
        batch_wait: Duration::from_millis(10),
    };
    SqliteStore::open(&settings, Arc::new(Ignore), Arc::new(|_| ()))
        .await
        .unwrap()
}

/// The steps of `sql`'s query plan (its parameters unbound, so NULL), on one of the
/// store's connections after `setup`.
pub async fn query_plan(store: &SqliteStore, setup: &str, sql: &str) -> Vec<String> {
    let mut conn = store.pool.acquire().await.unwrap();
    sqlx::raw_sql(sqlx::AssertSqlSafe(setup))
        .execute(&mut *conn)
        .await
        .unwrap();
    sqlx::query(sqlx::AssertSqlSafe(format!("EXPLAIN QUERY PLAN {sql}")))
        .fetch_all(&mut *conn)
        .await
        .unwrap()
        .iter()
        .map(|row| row.get::<String, _>(3))
        .collect()
}

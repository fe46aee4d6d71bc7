//! [`Database`](crate::store::Database): readiness, the decision secret, and the worker
//! lock that lets one retraining worker run on a database.

use std::time::Duration;

use super::{Subject, conformance};
use crate::store::Store;
use crate::store::database::WorkerLock;
use crate::store::open::Engine;

/// A reachable, migrated database says what it runs on, and every migration this build
/// embeds is applied (to another store opened on it as well: opening migrates nothing twice).
async fn readiness_names_the_engine_and_every_migration_is_applied(s: Subject) {
    let ready = s.store.readiness().await.unwrap();
    let engine = match s.engine {
        Engine::Sqlite => "sqlite",
        Engine::Postgres => "postgresql",
    };
    assert_eq!(ready.engine, engine);
    assert!(!ready.version.is_empty());
    assert!(ready.migrations_expected > 0);
    assert_eq!(ready.migrations_applied, ready.migrations_expected);
    let again = s.reopen().await.readiness().await.unwrap();
    assert_eq!(again, ready);
}

/// The decision secret is created on first use and kept: the same on every call, and the
/// same for another store on the database, whichever asks first.
async fn the_decision_secret_is_created_once_and_kept(s: Subject) {
    let other = s.reopen().await;
    let first = other.decision_secret().await.unwrap();
    assert!(first.len() >= 16, "{} bytes", first.len());
    assert_eq!(s.store.decision_secret().await.unwrap(), first);
    assert_eq!(other.decision_secret().await.unwrap(), first);
    let later = s.reopen().await;
    assert_eq!(later.decision_secret().await.unwrap(), first);
}

/// The worker lock of `store`, taken within a few seconds (a released lock may take a
/// moment to reach the server).
async fn lock_soon(store: &dyn Store) -> Option<WorkerLock> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    loop {
        let lock = store.lock_worker().await.unwrap();
        if lock.is_some() || tokio::time::Instant::now() >= deadline {
            return lock;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// On SQLite, one worker per database: while a store holds the lock, a second store on the
/// same database (and a second ask of the first) gets `None`, a store on another database
/// gets its own, and once the guard is dropped the second store gets it. On PostgreSQL every
/// worker runs, sharing the users by leases: every store gets the lock.
async fn a_second_store_waits_for_the_worker_lock_until_it_is_dropped(s: Subject) {
    let second = s.reopen().await;
    let held = s.store.lock_worker().await.unwrap().expect("free at first");
    if s.engine == Engine::Postgres {
        assert!(second.lock_worker().await.unwrap().is_some());
        assert!(s.store.lock_worker().await.unwrap().is_some());
        return;
    }
    assert!(
        second.lock_worker().await.unwrap().is_none(),
        "held by the first"
    );
    assert!(
        s.store.lock_worker().await.unwrap().is_none(),
        "one holder at a time"
    );
    let elsewhere = match s.engine {
        Engine::Sqlite => Subject::sqlite().await,
        Engine::Postgres => Subject::postgres("another database").await.unwrap(),
    };
    let theirs = elsewhere.store.lock_worker().await.unwrap();
    assert!(theirs.is_some(), "each database has its own");
    drop(held);
    let taken = lock_soon(&*second).await.expect("free once dropped");
    assert!(
        s.store.lock_worker().await.unwrap().is_none(),
        "now the second holds it"
    );
    drop(taken);
    assert!(lock_soon(&*s.store).await.is_some());
}

conformance!(
    readiness_names_the_engine_and_every_migration_is_applied,
    the_decision_secret_is_created_once_and_kept,
    a_second_store_waits_for_the_worker_lock_until_it_is_dropped,
);

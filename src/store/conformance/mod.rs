//! The store conformance suite: every behaviour of the [`Store`] interface that is not
//! about SQLite's file, run against both implementations. Each case is an `async fn` of a
//! [`Subject`]; [`conformance!`] makes a test of it per engine. On PostgreSQL each test gets
//! a database of its own, dropped afterwards, so tests run in parallel and leave nothing
//! behind; the PostgreSQL tests run when `TACTICIAN_TEST_POSTGRES_URL` names a server (CI
//! sets it) and say they were skipped otherwise.

mod changes;
mod dashboard;
mod database;
mod demonstrations;
mod exploration;
mod feedback;
mod fixtures;
mod leases;
mod models;
mod population;
mod tokens;
mod users;

use std::sync::Arc;
use std::time::Duration;

use sqlx::Connection;

use crate::store::open::{Engine, StoreSettings, open};
use crate::store::{Change, ChangeSink, Store};

/// The variable that names the PostgreSQL server of the tests, e.g.
/// `postgres://postgres@127.0.0.1:5432/postgres`.
pub const POSTGRES_URL_VAR: &str = "TACTICIAN_TEST_POSTGRES_URL";

/// Records the changes the store reports, in order.
#[derive(Default)]
pub struct Recorded(pub std::sync::Mutex<Vec<Change>>);

impl ChangeSink for Recorded {
    fn apply(&self, change: &Change) {
        if let Ok(mut changes) = self.0.lock() {
            changes.push(change.clone());
        }
    }
}

/// A store under test on a database of its own.
pub struct Subject {
    /// The store.
    pub store: Arc<dyn Store>,
    /// Which engine it runs on.
    pub engine: Engine,
    /// Its database URL.
    pub url: String,
    /// The changes it reported.
    pub changes: Arc<Recorded>,
    _place: Place,
}

/// Where a subject's database lives: held only to be removed on drop.
#[allow(dead_code)]
enum Place {
    Sqlite(tempfile::TempDir),
    Postgres(TempDatabase),
}

impl Subject {
    /// A SQLite store on a file in a temporary directory.
    pub async fn sqlite() -> Self {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        Self::open(url, Engine::Sqlite, Place::Sqlite(dir)).await
    }

    /// A PostgreSQL store on a fresh database of the server [`POSTGRES_URL_VAR`] names;
    /// `None`, having said so, without the variable. A server that the variable names but
    /// that does not answer fails the test.
    pub async fn postgres(test: &str) -> Option<Self> {
        let Ok(server) = std::env::var(POSTGRES_URL_VAR) else {
            eprintln!("{test}: skipped on PostgreSQL ({POSTGRES_URL_VAR} is not set)");
            return None;
        };
        let db = TempDatabase::create(&server).await;
        let url = db.url.clone();
        Some(Self::open(url, Engine::Postgres, Place::Postgres(db)).await)
    }

    async fn open(url: String, engine: Engine, place: Place) -> Self {
        let changes = Arc::new(Recorded::default());
        let (store, _writer) = open(&settings(&url), changes.clone(), Arc::new(|_| ()))
            .await
            .expect("the store opens");
        Self {
            store,
            engine,
            url,
            changes,
            _place: place,
        }
    }

    /// Another store on the same database, as another process would open it.
    pub async fn reopen(&self) -> Arc<dyn Store> {
        open(
            &settings(&self.url),
            Arc::new(Recorded::default()),
            Arc::new(|_| ()),
        )
        .await
        .expect("the store opens again")
        .0
    }

    /// Runs `sql` (portable between the engines) on a connection of its own: setup the
    /// interface has no operation for.
    pub async fn execute(&self, sql: &str) {
        match self.engine {
            Engine::Sqlite => {
                let mut conn = sqlx::SqliteConnection::connect(&self.url)
                    .await
                    .expect("a connection");
                sqlx::raw_sql(sqlx::AssertSqlSafe(sql.to_string()))
                    .execute(&mut conn)
                    .await
                    .expect("the statement runs");
                conn.close().await.expect("closed");
            }
            Engine::Postgres => {
                let mut conn = sqlx::PgConnection::connect(&self.url)
                    .await
                    .expect("a connection");
                sqlx::raw_sql(sqlx::AssertSqlSafe(sql.to_string()))
                    .execute(&mut conn)
                    .await
                    .expect("the statement runs");
                conn.close().await.expect("closed");
            }
        }
    }
}

/// The settings every subject's store opens with.
fn settings(url: &str) -> StoreSettings {
    StoreSettings {
        url: url.to_string(),
        max_batch: 64,
        batch_wait: Duration::from_millis(10),
        sqlite_readers: 2,
        pool_size: 4,
    }
}

/// A database of its own on the test server, dropped (its sessions ended) on drop.
struct TempDatabase {
    server: String,
    name: String,
    url: String,
}

impl TempDatabase {
    async fn create(server: &str) -> Self {
        let name = format!("tactician_test_{}", uuid::Uuid::now_v7().simple());
        let mut admin = sqlx::PgConnection::connect(server)
            .await
            .unwrap_or_else(|e| panic!("{POSTGRES_URL_VAR}={server} does not answer: {e}"));
        sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&mut admin)
            .await
            .expect("the test database is created");
        admin.close().await.expect("closed");
        let url = with_database(server, &name);
        Self {
            server: server.to_string(),
            name,
            url,
        }
    }
}

impl Drop for TempDatabase {
    fn drop(&mut self) {
        let (server, name) = (self.server.clone(), self.name.clone());
        // Drop cannot await, and the test's runtime may be ending: a thread of its own.
        let dropped = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("a runtime");
            runtime.block_on(async move {
                if let Ok(mut admin) = sqlx::PgConnection::connect(&server).await {
                    let sql = format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)");
                    let _ = sqlx::raw_sql(sqlx::AssertSqlSafe(sql))
                        .execute(&mut admin)
                        .await;
                    let _ = admin.close().await;
                }
            });
        });
        let _ = dropped.join();
    }
}

/// `server`'s URL with its database replaced by `name`.
pub fn with_database(server: &str, name: &str) -> String {
    let (base, query) = server
        .split_once('?')
        .map_or((server, None), |(b, q)| (b, Some(q)));
    let authority_end = base
        .find("://")
        .map(|i| i + 3)
        .and_then(|start| base[start..].find('/').map(|j| start + j))
        .unwrap_or(base.len());
    let mut url = format!("{}/{name}", &base[..authority_end]);
    if let Some(q) = query {
        url.push('?');
        url.push_str(q);
    }
    url
}

/// A test per engine for each case: `conformance!(case_a, case_b)` makes
/// `sqlite::case_a`, `postgres::case_a`, … in the calling module.
macro_rules! conformance {
    ($($case:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $case() {
                    super::$case($crate::store::conformance::Subject::sqlite().await).await;
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $case() {
                    if let Some(subject) =
                        $crate::store::conformance::Subject::postgres(stringify!($case)).await
                    {
                        super::$case(subject).await;
                    }
                }
            )*
        }
    };
}
pub(crate) use conformance;

#[test]
fn a_test_database_url_keeps_the_server_and_its_parameters() {
    assert_eq!(
        with_database("postgres://postgres@127.0.0.1:5432/postgres", "t1"),
        "postgres://postgres@127.0.0.1:5432/t1"
    );
    assert_eq!(
        with_database("postgres://u:p@db/x?sslmode=disable", "t2"),
        "postgres://u:p@db/t2?sslmode=disable"
    );
    assert_eq!(
        with_database("postgres://db:5432", "t3"),
        "postgres://db:5432/t3"
    );
}

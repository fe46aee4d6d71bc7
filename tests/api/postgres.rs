//! PostgreSQL for the integration tests: a database of its own per test on the server
//! `TACTICIAN_TEST_POSTGRES_URL` names (e.g. `postgres://postgres@127.0.0.1:5432/postgres`),
//! dropped when the test ends, passed or panicked; and the real binary on it as a replica
//! with an HTTP client. Without the variable a test says it was skipped and passes; with it
//! set and the server not answering, it fails.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::{Value, json};
use sqlx::{Connection, PgConnection, Row};

use crate::helpers::{ctx, metric_in};
use crate::process::ServerProcess;

/// The variable that names the test server.
pub const POSTGRES_URL_VAR: &str = "TACTICIAN_TEST_POSTGRES_URL";

/// A fresh database, dropped (its sessions ended) on drop.
pub struct TestDatabase {
    server: String,
    name: String,
    /// Its URL, for `--database-url`.
    pub url: String,
}

impl TestDatabase {
    /// A database `tactician_it_<uuid>` on the test server; `None`, having said `test` was
    /// skipped, without [`POSTGRES_URL_VAR`].
    pub async fn create(test: &str) -> Option<Self> {
        let Ok(server) = std::env::var(POSTGRES_URL_VAR) else {
            eprintln!("{test}: skipped on PostgreSQL ({POSTGRES_URL_VAR} is not set)");
            return None;
        };
        let name = format!("tactician_it_{}", uuid::Uuid::now_v7().simple());
        let mut admin = PgConnection::connect(&server)
            .await
            .unwrap_or_else(|e| panic!("{POSTGRES_URL_VAR}={server} does not answer: {e}"));
        sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&mut admin)
            .await
            .unwrap();
        admin.close().await.unwrap();
        let url = with_database(&server, &name);
        Some(Self { server, name, url })
    }

    /// A connection of the test's own, as another program would open.
    pub async fn connect(&self) -> PgConnection {
        PgConnection::connect(&self.url).await.unwrap()
    }

    /// Every stored (user_id, event_id) with how many rows it has.
    pub async fn stored_events(&self) -> Vec<(String, String, i64)> {
        let mut conn = self.connect().await;
        let rows = sqlx::query("SELECT user_id, event_id, COUNT(*) FROM feedback GROUP BY 1, 2")
            .fetch_all(&mut conn)
            .await
            .unwrap();
        conn.close().await.unwrap();
        rows.iter()
            .map(|r| (r.get(0), r.get(1), r.get(2)))
            .collect()
    }

    /// `user`'s retrain lease: owner, generation (claims so far), expiry and the server's
    /// clock now, ms; `None` before the first claim.
    pub async fn lease(&self, user: &str) -> Option<Lease> {
        let mut conn = self.connect().await;
        let row = sqlx::query(
            "SELECT owner, generation, expires_ms,
                    (extract(epoch FROM clock_timestamp()) * 1000)::bigint
             FROM retrain_leases WHERE user_id = $1",
        )
        .bind(user)
        .fetch_optional(&mut conn)
        .await
        .unwrap();
        conn.close().await.unwrap();
        row.map(|r| Lease {
            owner: r.get(0),
            generation: r.get(1),
            expires_ms: r.get(2),
            now_ms: r.get(3),
        })
    }

    /// The seq `user`'s latest gate run covered, and the seq of its newest event.
    pub async fn trained_through(&self, user: &str) -> (i64, i64) {
        let mut conn = self.connect().await;
        let row = sqlx::query(
            "SELECT COALESCE((SELECT trained_through FROM user_state WHERE user_id = $1), 0),
                    COALESCE((SELECT MAX(seq) FROM feedback WHERE user_id = $1), 0)",
        )
        .bind(user)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        conn.close().await.unwrap();
        (row.get(0), row.get(1))
    }

    /// When the change log recorded `user`'s version `version` as published, ms since the
    /// epoch (the publishing worker's clock, just before its commit: this host's).
    pub async fn published_at_ms(&self, user: &str, version: i64) -> Option<i64> {
        let mut conn = self.connect().await;
        let at = sqlx::query_scalar(
            "SELECT MIN(at_ms) FROM change_log
             WHERE kind = 'published' AND user_id = $1 AND version = $2",
        )
        .bind(user)
        .bind(version)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        conn.close().await.unwrap();
        at
    }
}

impl Drop for TestDatabase {
    fn drop(&mut self) {
        let (server, name) = (self.server.clone(), self.name.clone());
        // Drop cannot await, and the test's runtime may be ending (or panicking): a thread
        // and a runtime of its own.
        let dropped = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let sql = format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)");
                for _ in 0..5 {
                    if let Ok(mut admin) = PgConnection::connect(&server).await {
                        let done = sqlx::raw_sql(sqlx::AssertSqlSafe(sql.clone()))
                            .execute(&mut admin)
                            .await;
                        let _ = admin.close().await;
                        if done.is_ok() {
                            return;
                        }
                    }
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                eprintln!("could not drop the test database {name}");
            });
        });
        let _ = dropped.join();
    }
}

/// A retrain lease as stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    pub owner: String,
    pub generation: i64,
    pub expires_ms: i64,
    pub now_ms: i64,
}

/// `server`'s URL with its database replaced by `name`, its parameters kept.
fn with_database(server: &str, name: &str) -> String {
    let (base, query) = server
        .split_once('?')
        .map_or((server, None), |(b, q)| (b, Some(q)));
    let authority = base.find("://").map_or(0, |i| i + 3);
    let end = base[authority..]
        .find('/')
        .map_or(base.len(), |j| authority + j);
    match query {
        Some(q) => format!("{}/{name}?{q}", &base[..end]),
        None => format!("{}/{name}", &base[..end]),
    }
}

/// A `tactician serve` process on a test database, with a client.
pub struct Replica {
    pub process: ServerProcess,
    client: reqwest::Client,
}

/// Settings that make retrains come quickly: the population model at once, and one fit of
/// the paper's learner a retrain (no folds, no ensemble). These processes test sharing and
/// leases, not learning; and their training threads, which yield to every other thread,
/// get little of the machine while the other tests run beside them.
pub const FAST: [(&str, &str); 6] = [
    ("TACTICIAN_RETRAIN_DEBOUNCE_MS", "50"),
    ("TACTICIAN_RETRAIN_MAX_DELAY_MS", "500"),
    ("TACTICIAN_POPULATION_INTERVAL_SECS", "0"),
    ("TACTICIAN_LEARNERS", "paper"),
    ("TACTICIAN_MODEL_SELECTION", "split"),
    ("TACTICIAN_EXPLORATION", "uniform"),
];

impl Replica {
    /// Starts `--role role` on `db` with [`FAST`] and then `env`.
    pub fn start(db: &TestDatabase, role: &str, env: &[(&str, &str)]) -> Self {
        let mut all: Vec<(&str, &str)> = FAST.to_vec();
        all.push(("TACTICIAN_ROLE", role));
        all.extend_from_slice(env);
        Self {
            process: ServerProcess::start_url(&db.url, &all),
            client: reqwest::Client::builder()
                .timeout(Duration::from_secs(10))
                .build()
                .unwrap(),
        }
    }

    pub fn url(&self, path: &str) -> String {
        self.process.url(path)
    }

    /// POSTs `body`; `None` when the process did not answer.
    pub async fn try_post(&self, path: &str, body: &Value) -> Option<(StatusCode, Value)> {
        let r = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .ok()?;
        let status = r.status();
        Some((status, r.json().await.unwrap_or(Value::Null)))
    }

    pub async fn post(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        self.try_post(path, body)
            .await
            .unwrap_or_else(|| panic!("{path}: no answer"))
    }

    pub async fn get(&self, path: &str) -> (StatusCode, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn feedback(&self, user: &str, body: &Value) -> (StatusCode, Value) {
        self.post(&format!("/v1/users/{user}/feedback"), body).await
    }

    /// An unexplored decision for `user` in `context`.
    pub async fn decide(&self, user: &str, context: Value) -> Value {
        let (status, d) = self
            .post(
                &format!("/v1/users/{user}/decisions"),
                &json!({"context": context, "explore": false}),
            )
            .await;
        assert_eq!(status, StatusCode::OK, "{d}");
        d
    }

    /// The version of `user`'s personal model this process serves; `None` while it serves
    /// another source.
    pub async fn served_version(&self, user: &str) -> Option<i64> {
        let d = self.decide(user, ctx(50.0, 30.0, 90.0)).await;
        (d["policy"]["source"] == "personal").then(|| d["policy"]["model_version"].as_i64())?
    }

    pub async fn model(&self, user: &str) -> Value {
        let (status, model) = self.get(&format!("/v1/users/{user}/model")).await;
        assert_eq!(status, StatusCode::OK, "{model}");
        model
    }

    /// Every version of `user`'s model, newest first, through every page.
    pub async fn versions(&self, user: &str) -> Vec<Value> {
        let mut all = Vec::new();
        let mut cursor = String::new();
        loop {
            let path = format!("/v1/users/{user}/model/versions?limit=50{cursor}");
            let (status, page) = self.get(&path).await;
            assert_eq!(status, StatusCode::OK, "{page}");
            all.extend(page["versions"].as_array().unwrap().iter().cloned());
            match page["next_cursor"].as_str() {
                Some(next) => cursor = format!("&cursor={next}"),
                None => return all,
            }
        }
    }

    /// A metric's value over the label sets containing `labels` ("" for all).
    pub async fn metric(&self, name: &str, labels: &str) -> f64 {
        let text = self
            .client
            .get(self.url("/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        metric_in(&text, name, labels)
    }

    /// SIGKILL, and reap.
    pub fn kill(self) {
        self.process.kill();
    }

    /// SIGKILL by its pid, while tasks still hold the replica; it is reaped when dropped.
    pub fn sigkill(&self) {
        let pid = self.process.pid().to_string();
        let status = std::process::Command::new("kill")
            .args(["-KILL", &pid])
            .status()
            .unwrap();
        assert!(status.success(), "kill -KILL {pid}");
    }
}

//! `spawn_app` and typed helpers for each endpoint.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tactician::config::ServeArgs;
use tactician::domain::context::Context;
use tactician::sim::subjects::{Session, Subject, run_protocol};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// A running server with its own database file.
pub struct TestApp {
    pub address: SocketAddr,
    pub client: reqwest::Client,
    pub db_path: PathBuf,
    shutdown: CancellationToken,
    task: Option<JoinHandle<Result<(), tactician::app::AppError>>>,
    _dir: Option<tempfile::TempDir>,
    /// A PostgreSQL database of its own, dropped with the app.
    _database: Option<crate::postgres::TestDatabase>,
}

/// Settings for tests: a fast debounce and an immediate population model.
pub fn test_settings(db_path: &Path) -> ServeArgs {
    let mut args = ServeArgs::defaults();
    args.listen = "127.0.0.1:0".parse().unwrap();
    args.database_url = format!("sqlite://{}", db_path.display());
    args.retrain_debounce_ms = 50;
    args.retrain_max_delay_ms = 500;
    args.population_interval_secs = 0;
    args
}

/// A server on a fresh database.
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

/// A server on a fresh database, with settings changed by `tweak`.
pub async fn spawn_app_with(tweak: impl FnOnce(&mut ServeArgs)) -> TestApp {
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("tactician.db");
    let mut args = test_settings(&db_path);
    tweak(&mut args);
    let mut app = start(args, db_path).await;
    app._dir = Some(dir);
    app
}

/// A server on a fresh PostgreSQL database (`crate::postgres`), with the settings of
/// [`spawn_app`]; `None`, having said `test` was skipped, when no test server is named.
pub async fn spawn_postgres_app(test: &str) -> Option<TestApp> {
    let database = crate::postgres::TestDatabase::create(test).await?;
    let mut args = test_settings(Path::new(""));
    args.database_url = database.url.clone();
    let mut app = start(args, PathBuf::new()).await;
    app._database = Some(database);
    Some(app)
}

/// A test per engine for each case (an `async fn(TestApp)`), as the store's conformance
/// suite does: `on_each_engine!(a, b)` makes `sqlite::a`, `postgres::a`, … in the calling
/// module, the PostgreSQL ones on a database of their own (skipped, saying so, without
/// `TACTICIAN_TEST_POSTGRES_URL`).
macro_rules! on_each_engine {
    ($($case:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $case() {
                    super::$case($crate::helpers::spawn_app().await).await;
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $case() {
                    if let Some(app) = $crate::helpers::spawn_postgres_app(stringify!($case)).await {
                        super::$case(app).await;
                    }
                }
            )*
        }
    };
}
pub(crate) use on_each_engine;

/// A server on an existing database file.
pub async fn start(args: ServeArgs, db_path: PathBuf) -> TestApp {
    let listener = tokio::net::TcpListener::bind(args.listen).await.unwrap();
    let address = listener.local_addr().unwrap();
    let shutdown = CancellationToken::new();
    let task = tokio::spawn(tactician::app::run(args, listener, shutdown.clone()));
    let app = TestApp {
        address,
        client: reqwest::Client::new(),
        db_path,
        shutdown,
        task: Some(task),
        _dir: None,
        _database: None,
    };
    app.wait_ready().await;
    app
}

/// Polls `check` until it returns `Some`, or fails after `deadline`.
pub async fn eventually<T, F, Fut>(deadline: Duration, what: &str, mut check: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let start = Instant::now();
    loop {
        if let Some(v) = check().await {
            return v;
        }
        assert!(start.elapsed() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

pub fn ctx(front: f64, rear: f64, speed: f64) -> Value {
    json!({"front_gap_m": front, "rear_gap_m": rear, "rear_speed_kph": speed})
}

pub fn ctx_json(c: &Context) -> Value {
    let [f, r, s] = c.values();
    ctx(f, r, s)
}

/// A subject's protocol data for `seed`.
pub fn session(subject: &Subject, seed: u64) -> Session {
    run_protocol(subject, &mut ChaCha8Rng::seed_from_u64(seed))
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.address)
    }

    async fn wait_ready(&self) {
        let client = self.client.clone();
        let url = self.url("/readyz");
        eventually(Duration::from_secs(10), "readiness", || {
            let (client, url) = (client.clone(), url.clone());
            async move {
                let r = client.get(&url).send().await.ok()?;
                (r.status() == StatusCode::OK).then_some(())
            }
        })
        .await;
    }

    /// Stops the server gracefully and waits until it has committed everything.
    pub async fn stop(mut self) -> (PathBuf, Option<tempfile::TempDir>) {
        self.shutdown.cancel();
        if let Some(task) = self.task.take() {
            task.await.unwrap().unwrap();
        }
        (self.db_path.clone(), self._dir.take())
    }

    pub async fn post(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        let r = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn post_raw(
        &self,
        path: &str,
        content_type: &str,
        body: Vec<u8>,
    ) -> (StatusCode, String, Value) {
        let r = self
            .client
            .post(self.url(path))
            .header("content-type", content_type)
            .body(body)
            .send()
            .await
            .unwrap();
        let status = r.status();
        let ct = r
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default();
        (status, ct, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn get(&self, path: &str) -> (StatusCode, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn get_text(&self, path: &str) -> (StatusCode, String) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        (r.status(), r.text().await.unwrap())
    }

    pub async fn delete(&self, path: &str) -> StatusCode {
        self.client
            .delete(self.url(path))
            .send()
            .await
            .unwrap()
            .status()
    }

    pub async fn decide(&self, user: &str, context: Value, explore: bool) -> Value {
        let (status, body) = self
            .post(
                &format!("/v1/users/{user}/decisions"),
                &json!({"context": context, "explore": explore}),
            )
            .await;
        assert_eq!(status, StatusCode::OK, "{body}");
        body
    }

    pub async fn feedback(&self, user: &str, body: Value) -> (StatusCode, Value) {
        self.post(&format!("/v1/users/{user}/feedback"), &body)
            .await
    }

    pub async fn demonstration(&self, user: &str, body: Value) -> (StatusCode, Value) {
        self.post(&format!("/v1/users/{user}/demonstrations"), &body)
            .await
    }

    pub async fn model(&self, user: &str) -> (StatusCode, Value) {
        self.get(&format!("/v1/users/{user}/model")).await
    }

    /// Posts a subject's whole session: 180 feedback trials and the 48-context test set.
    pub async fn post_session(&self, user: &str, s: &Session) {
        for (id, f) in &s.feedback {
            let (status, body) = self
                .feedback(
                    user,
                    json!({"event_id": id, "context": ctx_json(&f.context),
                           "action": f.action.as_str(), "reward": f.reward.as_i64()}),
                )
                .await;
            assert_eq!(status, StatusCode::CREATED, "{body}");
        }
        for (i, d) in s.test_set.iter().enumerate() {
            let (status, body) = self
                .demonstration(user, json!({"event_id": format!("demo-{i}"), "context": ctx_json(&d.context), "action": d.action.as_str()}))
                .await;
            assert_eq!(status, StatusCode::CREATED, "{body}");
        }
    }

    /// Waits until the user's latest feedback has been through the gate.
    pub async fn settled_model(&self, user: &str) -> Value {
        eventually(
            Duration::from_secs(60),
            &format!("{user}'s retrain"),
            || async {
                let (status, body) = self.model(user).await;
                (status == StatusCode::OK
                    && body["pending_retrain"] == false
                    && !body["gate"]["verdict"].is_null())
                .then_some(body)
            },
        )
        .await
    }

    /// A metric's value summed over its label sets.
    pub async fn metric(&self, name: &str) -> f64 {
        let (_, text) = self.get_text("/metrics").await;
        metric_in(&text, name, "")
    }
}

/// A metric's value in the exposition `text`, summed over its label sets that contain
/// `labels` (e.g. `outcome="passed"`; "" for all of them).
pub fn metric_in(text: &str, name: &str, labels: &str) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(name) && l[name.len()..].starts_with(['{', ' ']))
        .filter(|l| l.contains(labels))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

impl TestApp {
    /// A metric's value for the label sets containing `labels` (e.g. `outcome="passed"`).
    pub async fn metric_with(&self, name: &str, labels: &str) -> f64 {
        let (_, text) = self.get_text("/metrics").await;
        metric_in(&text, name, labels)
    }
}

impl TestApp {
    /// GET with a bearer token.
    pub async fn get_with(&self, path: &str, token: &str) -> (StatusCode, Value) {
        let r = self
            .client
            .get(self.url(path))
            .bearer_auth(token)
            .send()
            .await
            .unwrap();
        let status = r.status();
        (status, r.json().await.unwrap_or(Value::Null))
    }
}

/// Creates a token through the API and returns its id and secret. `admin` is the bearer
/// token to create it with, or `None` while the server is still anonymous (no token exists).
pub async fn create_token(app: &TestApp, admin: Option<&str>, body: Value) -> (String, String) {
    let mut r = app.client.post(app.url("/v1/tokens")).json(&body);
    if let Some(t) = admin {
        r = r.bearer_auth(t);
    }
    let response = r.send().await.unwrap();
    assert_eq!(response.status(), StatusCode::CREATED);
    let v: Value = response.json().await.unwrap();
    (
        v["id"].as_str().unwrap().to_string(),
        v["token"].as_str().unwrap().to_string(),
    )
}

/// Runs `sql` on the database file at `db` directly, as another program would: for data
/// the API cannot write (an older release's rows, a newer one's migration).
pub async fn run_sql(db: &Path, sql: &str) {
    use sqlx::Connection;
    let url = format!("sqlite://{}", db.display());
    let mut conn = sqlx::SqliteConnection::connect(&url).await.unwrap();
    sqlx::raw_sql(sqlx::AssertSqlSafe(sql.to_string()))
        .execute(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
}

/// Posts `n` events on the paper's grid answered by `wants_change(front, rear, speed)`.
pub async fn post_grid_events(
    app: &TestApp,
    user: &str,
    first: usize,
    n: usize,
    seed: u64,
    wants_change: impl Fn(f64, f64, f64) -> bool,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in first..first + n {
        let v: Vec<f64> = tactician::domain::context::FEATURES
            .iter()
            .map(|f| f.levels[rng.random_range(0..f.levels.len())])
            .collect();
        let change = rng.random_bool(0.5);
        let agreed = change == wants_change(v[0], v[1], v[2]);
        let (status, body) = app
            .feedback(
                user,
                json!({"event_id": format!("g{i}"), "context": ctx(v[0], v[1], v[2]),
                       "action": if change { "lane_change" } else { "lane_keep" },
                       "reward": if agreed { 1 } else { -1 }}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{body}");
    }
}

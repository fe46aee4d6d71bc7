//! Crash safety: concurrent clients post feedback while the real binary is killed with
//! SIGKILL at random moments. Every event that got a 201 (or a 200 duplicate) is stored
//! exactly once, the file passes `PRAGMA integrity_check`, and retrains pending at a kill
//! complete after the restart; the same on PostgreSQL. A clean stop (SIGTERM) and the
//! one-shot commands leave the database as one file.
//!
//! `TACTICIAN_CRASH_CYCLES` sets the number of kill/restart cycles (20 by default on SQLite,
//! 5 on PostgreSQL; CI runs the default, a longer run is e.g. 200).

use std::collections::HashSet;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, eventually};
use crate::postgres::TestDatabase;
use crate::process::{ServerProcess, inspect};

const CLIENTS: usize = 4;

/// The database a crash test kills servers on.
enum Crashed<'a> {
    Sqlite(&'a Path),
    Postgres(&'a TestDatabase),
}

impl Crashed<'_> {
    fn engine(&self) -> &'static str {
        match self {
            Self::Sqlite(_) => "SQLite",
            Self::Postgres(_) => "PostgreSQL",
        }
    }

    fn start(&self) -> ServerProcess {
        self.start_with(&[])
    }

    fn start_with(&self, env: &[(&str, &str)]) -> ServerProcess {
        match self {
            Self::Sqlite(db) => ServerProcess::start(db, env),
            Self::Postgres(db) => ServerProcess::start_url(&db.url, env),
        }
    }

    /// Every stored (user_id, event_id) with its count, the SQLite file checked first.
    async fn stored(&self) -> Vec<(String, String, i64)> {
        match self {
            Self::Sqlite(db) => {
                let (integrity, stored) = inspect(db).await;
                assert_eq!(integrity, "ok");
                stored
            }
            Self::Postgres(db) => db.stored_events().await,
        }
    }
}

fn crash_cycles(default: u64) -> u64 {
    std::env::var("TACTICIAN_CRASH_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_events_survive_sigkill_exactly_once() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("crash.db");
    sigkill_cycles(&Crashed::Sqlite(&db), crash_cycles(20)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_events_survive_sigkill_exactly_once_on_postgres() {
    let test = "acknowledged_events_survive_sigkill_exactly_once_on_postgres";
    if let Some(db) = TestDatabase::create(test).await {
        sigkill_cycles(&Crashed::Postgres(&db), crash_cycles(5)).await;
    }
}

async fn sigkill_cycles(db: &Crashed<'_>, cycles: u64) {
    let acknowledged: Arc<Mutex<HashSet<(String, String)>>> = Arc::default();
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(5))
        .build()
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2026);

    for cycle in 0..cycles {
        let server = db.start();
        let base = server.url("");
        let mut tasks = Vec::new();
        for k in 0..CLIENTS {
            let (client, base, acked) = (client.clone(), base.clone(), Arc::clone(&acknowledged));
            tasks.push(tokio::spawn(async move {
                let user = format!("crash-{k}");
                for i in 0.. {
                    let event = format!("c{cycle}-k{k}-{i}");
                    let body = json!({"event_id": event, "reward": if i % 3 == 0 { -1 } else { 1 },
                                      "context": ctx(40.0 + f64::from(i % 5) * 10.0, 30.0, 90.0), "action": "lane_keep"});
                    match client.post(format!("{base}/v1/users/{user}/feedback")).json(&body).send().await {
                        Ok(r) if r.status() == StatusCode::CREATED || r.status() == StatusCode::OK => {
                            acked.lock().unwrap().insert((user.clone(), event));
                        }
                        Ok(r) => assert!(r.status() == StatusCode::SERVICE_UNAVAILABLE, "unexpected {}", r.status()),
                        Err(_) => return, // the server is gone
                    }
                }
            }));
        }
        tokio::time::sleep(Duration::from_millis(rng.random_range(30..300))).await;
        server.kill();
        for t in tasks {
            t.await.unwrap();
        }
    }

    let server = db.start();
    let stored = db.stored().await;
    assert!(
        stored.iter().all(|(_, _, n)| *n == 1),
        "an event is stored twice"
    );
    let stored: HashSet<(String, String)> = stored.into_iter().map(|(u, e, _)| (u, e)).collect();
    let acked = acknowledged.lock().unwrap().clone();
    let lost: Vec<_> = acked.difference(&stored).collect();
    assert!(
        lost.is_empty(),
        "{} acknowledged events lost, e.g. {:?}",
        lost.len(),
        lost.first()
    );
    assert!(
        acked.len() > cycles as usize,
        "too few events were acknowledged to test anything"
    );
    eprintln!(
        "crash test on {}: {cycles} cycles, {} acknowledged events all stored once",
        db.engine(),
        acked.len()
    );

    // Retrains that were pending at the last kill complete.
    for k in 0..CLIENTS {
        let url = server.url(&format!("/v1/users/crash-{k}/model"));
        eventually(
            Duration::from_secs(60),
            "pending retrains after the restart",
            || async {
                let model: serde_json::Value =
                    client.get(&url).send().await.ok()?.json().await.ok()?;
                (model["pending_retrain"] == false && !model["gate"]["verdict"].is_null())
                    .then_some(())
            },
        )
        .await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_every_role_cleanly_with_acknowledged_writes_kept() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("term.db");
    sigterm_each_role(&Crashed::Sqlite(&db)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_every_role_cleanly_on_postgres() {
    if let Some(db) = TestDatabase::create("sigterm_stops_every_role_cleanly_on_postgres").await {
        sigterm_each_role(&Crashed::Postgres(&db)).await;
    }
}

/// Each role, started on `db` and sent SIGTERM, exits 0 within 30 s (or is killed and the
/// test fails), keeping what it acknowledged; on SQLite it leaves one file.
async fn sigterm_each_role(db: &Crashed<'_>) {
    let client = reqwest::Client::new();
    for role in ["all", "api", "worker"] {
        let mut server = db.start_with(&[("TACTICIAN_ROLE", role)]);
        if role != "worker" {
            let body = json!({"event_id": format!("term-{role}"), "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
            let r = client
                .post(server.url("/v1/users/term/feedback"))
                .json(&body)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::CREATED);
        }
        let status = std::process::Command::new("kill")
            .args(["-TERM", &server.pid().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        let exit = loop {
            if let Some(code) = server.child.try_wait().unwrap() {
                break code;
            }
            // Killed on drop: a hung server fails the test instead of hanging it.
            assert!(
                std::time::Instant::now() < deadline,
                "{role} on {} did not stop on SIGTERM",
                db.engine()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert!(exit.success(), "{role} exited with an error");
        if let Crashed::Sqlite(path) = db {
            assert_one_file(path, role);
        }
    }
    let stored = db.stored().await;
    assert_eq!(stored.len(), 2, "{stored:?}");
}

/// After a clean stop or a one-shot command the database is one file: SQLite folded its
/// write-ahead log in when the last connection closed, so the file can be copied on its own.
fn assert_one_file(db: &std::path::Path, after: &str) {
    for suffix in ["-wal", "-shm"] {
        let mut side = db.as_os_str().to_owned();
        side.push(suffix);
        assert!(
            !std::path::Path::new(&side).exists(),
            "{} is left after {after}",
            side.to_string_lossy()
        );
    }
}

#[test]
fn one_shot_commands_leave_the_database_as_one_file() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("commands.db");
    let url = format!("sqlite://{}", db.display());
    let copy = dir.path().join("copy.db");
    let commands: [&[&str]; 4] = [
        &["migrate"],
        &["token", "create", "--role", "admin"],
        &["token", "list"],
        &["backup", copy.to_str().unwrap()],
    ];
    for args in commands {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
            .args(args)
            .args(["--database-url", &url])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_one_file(&db, &args.join(" "));
    }
    assert_one_file(&copy, "backup");
}

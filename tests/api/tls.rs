//! TLS to PostgreSQL by the URL's `sslmode`, against the test server's own certificate: a
//! Debian cluster serves the `ssl-cert` package's self-signed one for `localhost`, and
//! `.ci/postgres.sh` turns TLS on where it is off. Skipped, saying so, without
//! `TACTICIAN_TEST_POSTGRES_URL`.

use std::path::{Path, PathBuf};
use std::process::Command;

use reqwest::StatusCode;
use serde_json::json;
use sqlx::{Connection, Row};

use crate::helpers::{start, test_settings};
use crate::postgres::TestDatabase;

/// `url` with `parameters` added to its query.
fn with_parameters(url: &str, parameters: &str) -> String {
    let joiner = if url.contains('?') { '&' } else { '?' };
    format!("{url}{joiner}{parameters}")
}

/// The service's connections to `db` (all but the asking one): how many, and how many are
/// encrypted.
async fn connections(db: &TestDatabase) -> (i64, i64) {
    let mut conn = db.connect().await;
    let row = sqlx::query(
        "SELECT COUNT(*), COUNT(*) FILTER (WHERE s.ssl)
         FROM pg_stat_activity a JOIN pg_stat_ssl s USING (pid)
         WHERE a.datname = current_database() AND a.pid <> pg_backend_pid()",
    )
    .fetch_one(&mut conn)
    .await
    .unwrap();
    conn.close().await.unwrap();
    (row.get(0), row.get(1))
}

/// A server on `url`: stores the feedback event `event` (201) and answers the readiness
/// probe with 200, then reports its connections to `db` before it stops.
async fn serve_on(db: &TestDatabase, url: String, event: &str) -> (i64, i64) {
    let mut args = test_settings(Path::new(""));
    args.database_url = url;
    let app = start(args, PathBuf::new()).await;
    let (status, body) = app
        .feedback(
            "tls",
            json!({"event_id": event, "reward": 1, "action": "lane_keep",
                   "context": {"front_gap_m": 40, "rear_gap_m": 20, "rear_speed_kph": 80}}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    let (status, ready) = app.get("/readyz").await;
    assert_eq!(status, StatusCode::OK, "{ready}");
    let seen = connections(db).await;
    app.stop().await;
    seen
}

fn migrate(url: &str) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args(["migrate", "--database-url", url])
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sslmode_encrypts_the_connections_and_verifies_the_servers_certificate() {
    let Some(db) = TestDatabase::create("tls").await else {
        return;
    };
    let mut conn = db.connect().await;
    let ssl: String = sqlx::query_scalar("SHOW ssl")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(
        ssl, "on",
        "the test server has TLS off: run .ci/postgres.sh"
    );
    let certificate: String = sqlx::query_scalar("SHOW ssl_cert_file")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
    assert!(
        certificate.starts_with('/'),
        "the server's certificate {certificate} is not a path this test can read"
    );

    // Plain, then encrypted: the count of encrypted connections tells them apart.
    let (plain, encrypted) =
        serve_on(&db, with_parameters(&db.url, "sslmode=disable"), "plain").await;
    assert!(plain > 0);
    assert_eq!(encrypted, 0, "sslmode=disable");
    let (all, encrypted) = serve_on(&db, with_parameters(&db.url, "sslmode=require"), "tls").await;
    assert!(all > 0);
    assert_eq!(
        encrypted, all,
        "sslmode=require: every connection encrypted"
    );

    // Verification: the self-signed certificate is trusted only when named as the root, and
    // only for the name it carries (localhost, not 127.0.0.1).
    let (on_localhost, on_address) = if db.url.contains("127.0.0.1") {
        (db.url.replacen("127.0.0.1", "localhost", 1), db.url.clone())
    } else if db.url.contains("localhost") {
        (db.url.clone(), db.url.replacen("localhost", "127.0.0.1", 1))
    } else {
        panic!("the test server must be this machine's, as localhost or 127.0.0.1");
    };
    let (ok, stderr) = migrate(&with_parameters(&on_localhost, "sslmode=verify-full"));
    assert!(!ok);
    assert!(stderr.contains("invalid peer certificate"), "{stderr}");
    let rooted = format!("sslmode=verify-full&sslrootcert={certificate}");
    let (ok, stderr) = migrate(&with_parameters(&on_address, &rooted));
    assert!(!ok);
    assert!(
        stderr.contains("not valid for name \"127.0.0.1\""),
        "{stderr}"
    );
    let (ok, stderr) = migrate(&with_parameters(&on_localhost, &rooted));
    assert!(ok, "{stderr}");
}

//! The durable-write baseline for the feedback benchmark: a plain sqlx loop inserting one
//! feedback row per transaction with `synchronous=FULL` (WAL) into a file, for a number of
//! seconds, on the same disk as the service's database. Prints `rows_per_second <n>`. Given
//! a `postgres://` URL instead of a path, the same loop runs on PostgreSQL with
//! `synchronous_commit` on.
//!
//! `cargo run --release --example durable_baseline -- /tmp/baseline.db 5`
//! `cargo run --release --example durable_baseline -- postgres://postgres@127.0.0.1/b 5`

use std::str::FromStr;
use std::time::{Duration, Instant};

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqliteSynchronous};
use sqlx::{ConnectOptions, Connection};

#[tokio::main]
async fn main() -> Result<(), sqlx::Error> {
    let mut args = std::env::args().skip(1);
    let path = args.next().unwrap_or_else(|| "baseline.db".into());
    let seconds: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(5);
    if path.starts_with("postgres") {
        return postgres(&path, seconds).await;
    }
    let mut conn = SqliteConnectOptions::from_str(&format!("sqlite://{path}"))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .connect()
        .await?;
    sqlx::query(
        "CREATE TABLE IF NOT EXISTS feedback (seq INTEGER PRIMARY KEY, user_id TEXT NOT NULL,
         event_id TEXT NOT NULL, front_gap_m REAL, rear_gap_m REAL, rear_speed_kph REAL,
         action TEXT, reward INTEGER, received_at TEXT, UNIQUE (user_id, event_id))",
    )
    .execute(&mut conn)
    .await?;
    let started = Instant::now();
    let mut rows = 0u64;
    while started.elapsed() < Duration::from_secs(seconds) {
        let mut tx = conn.begin().await?;
        sqlx::query(
            "INSERT INTO feedback (user_id, event_id, front_gap_m, rear_gap_m, rear_speed_kph,
             action, reward, received_at) VALUES (?, ?, 50, 30, 90, 'lane_keep', 1, '2026-12-13T00:00:00Z')",
        )
        .bind(format!("user-{}", rows % 1000))
        .bind(format!("event-{rows}"))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        rows += 1;
    }
    println!(
        "rows_per_second {:.0}",
        rows as f64 / started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The same loop on PostgreSQL: one row, one transaction, one durable commit.
async fn postgres(url: &str, seconds: u64) -> Result<(), sqlx::Error> {
    let mut conn = sqlx::postgres::PgConnectOptions::from_str(url)?
        .options([("synchronous_commit", "on")])
        .connect()
        .await?;
    sqlx::query(
        "CREATE TABLE IF NOT EXISTS feedback (seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
         user_id TEXT NOT NULL, event_id TEXT NOT NULL, front_gap_m DOUBLE PRECISION,
         rear_gap_m DOUBLE PRECISION, rear_speed_kph DOUBLE PRECISION, action TEXT,
         reward BIGINT, received_at TEXT, UNIQUE (user_id, event_id))",
    )
    .execute(&mut conn)
    .await?;
    let started = Instant::now();
    let mut rows = 0u64;
    while started.elapsed() < Duration::from_secs(seconds) {
        let mut tx = conn.begin().await?;
        sqlx::query(
            "INSERT INTO feedback (user_id, event_id, front_gap_m, rear_gap_m, rear_speed_kph,
             action, reward, received_at)
             VALUES ($1, $2, 50, 30, 90, 'lane_keep', 1, '2026-12-13T00:00:00Z')",
        )
        .bind(format!("user-{}", rows % 1000))
        .bind(format!("event-{rows}"))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        rows += 1;
    }
    println!(
        "rows_per_second {:.0}",
        rows as f64 / started.elapsed().as_secs_f64()
    );
    Ok(())
}

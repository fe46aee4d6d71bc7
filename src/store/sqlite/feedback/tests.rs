//! What only the SQLite feedback log has, against a real database file: its query plans,
//! the append run's transaction and incarnation counter, and the migration of the marks
//! table. What every store does is the conformance suite's (`store::conformance::feedback`).

use sqlx::ConnectOptions;

use super::append;
use super::{PENDING_SQL, UNTRAINED_SQL};
use crate::store::feedback::{LogRead, NewFeedback};
use crate::store::sqlite::connection::{MIGRATOR, direct_connection, options};
use crate::store::sqlite::test_support::{event, query_plan, store_at, temp_store};
use crate::store::{Appended, FeedbackLog};

fn untrained(read: &LogRead) -> Vec<(i64, String, i64, i64)> {
    read.events
        .iter()
        .map(|e| (e.seq, e.user_id.to_string(), e.incarnation, e.received_ms))
        .collect()
}

/// A database migrated from the marks table (before migration 0004) keeps its waiting
/// users: the watermark starts at the lowest `trained_through` of a marked user, so the
/// schedule's first read finds every untrained event; without marks it starts at the end.
#[tokio::test]
async fn an_older_database_with_retrain_marks_keeps_its_waiting_users() {
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("0003");
    std::fs::create_dir(&old).unwrap();
    let ours = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations/sqlite");
    for m in MIGRATOR.iter().take(3) {
        let name = format!("{:04}_{}.sql", m.version, m.description.replace(' ', "_"));
        std::fs::copy(ours.join(&name), old.join(&name)).unwrap();
    }
    let old = sqlx::migrate::Migrator::new(old).await.unwrap();
    for (with_marks, watermark) in [(true, 2), (false, 6)] {
        let url = format!(
            "sqlite://{}",
            dir.path().join(format!("{with_marks}.db")).display()
        );
        let mut conn = options(&url).unwrap().connect().await.unwrap();
        old.run_direct(None, &mut conn, false).await.unwrap();
        // Seqs: a1 b1 a2 c1 b2 a3. a is trained through 3, b through 2, c through 4, so
        // b2 (5) and a3 (6) are untrained and a and b are marked.
        let mut sql =
            String::from("INSERT INTO users VALUES ('a', 1, ''), ('b', 2, ''), ('c', 3, '');");
        for user in ["a", "b", "a", "c", "b", "a"] {
            sql.push_str(&format!(
                "INSERT INTO feedback (user_id, event_id, front_gap_m, rear_gap_m,
                     rear_speed_kph, action, reward, propensity, occurred_at, received_at,
                     fingerprint)
                 VALUES ('{user}', hex(randomblob(8)), 50, 30, 90, 'lane_keep', 1, 1,
                     '1970-01-01T00:00:00.010Z', '1970-01-01T00:00:00.010Z', x'00');"
            ));
        }
        sql.push_str(
            "INSERT INTO user_state (user_id, trained_through)
                 VALUES ('a', 3), ('b', 2), ('c', 4);",
        );
        if with_marks {
            sql.push_str(
                "INSERT INTO retrain_marks (user_id, first_ms, last_ms, last_seq)
                     VALUES ('a', 10, 10, 6), ('b', 10, 10, 5);",
            );
        }
        sqlx::raw_sql(sqlx::AssertSqlSafe(sql))
            .execute(&mut conn)
            .await
            .unwrap();
        sqlx::Connection::close(conn).await.unwrap();

        let (store, _writer) = store_at(&url).await;
        assert_eq!(store.retrain_watermark().await.unwrap(), watermark);
        let read = store.untrained_feedback(watermark, 100).await.unwrap();
        let expected: &[(i64, String, i64, i64)] = if with_marks {
            &[(5, "b".into(), 2, 10), (6, "a".into(), 1, 10)]
        } else {
            &[]
        };
        assert_eq!(untrained(&read), expected);
        let marks_table: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM sqlite_schema WHERE name LIKE 'retrain_marks%'",
        )
        .fetch_one(&store.pool)
        .await
        .unwrap();
        assert_eq!(marks_table, 0, "the marks table and its indexes are gone");
    }
}

/// The worker reads the log after every retrain and the metrics count the waiting users
/// on every scrape, so neither may read the whole feedback table: a range of rowids,
/// key lookups for the rest.
#[tokio::test]
async fn reading_the_log_and_counting_waiting_users_read_no_whole_table() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _writer) = temp_store(&dir).await;
    for sql in [UNTRAINED_SQL, PENDING_SQL] {
        let plan = query_plan(&store, "", sql).await;
        assert!(
            plan.iter()
                .any(|s| s.starts_with("SEARCH f USING INTEGER PRIMARY KEY (rowid>?")),
            "{plan:#?}"
        );
        // The only scan allowed is of the counted users just gathered.
        let mut scans = plan.iter().filter(|s| s.starts_with("SCAN"));
        assert!(scans.all(|s| s == "SCAN untrained"), "{plan:#?}");
    }
}

/// The incarnations of the users on `conn`, by user id.
async fn incarnations(conn: &mut sqlx::SqliteConnection) -> Vec<(String, i64)> {
    sqlx::query_as("SELECT user_id, incarnation FROM users ORDER BY user_id")
        .fetch_all(conn)
        .await
        .unwrap()
}

/// A run that ends its batch commits in its own script, one that does not leaves the
/// transaction to the caller, and new users are numbered after the incarnation counter in
/// the run's order. (What a run answers and stores, the same on every store, is the
/// conformance suite's: `store::conformance::feedback`.)
#[tokio::test]
async fn a_feedback_run_commits_only_when_last_and_numbers_new_users_after_the_counter() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("t.db").display());
    let mut conn = direct_connection(&url).await.unwrap();
    let mut other_fields = event("b", "e1", 20);
    other_fields.fingerprint = [9; 32];
    // Retries and conflicts take the run's slower path, which tells them apart.
    let run = [
        event("a", "e1", 10),
        event("b", "e1", 20),
        event("a", "e1", 10),
        other_fields,
    ];
    let refs: Vec<&NewFeedback> = run.iter().collect();
    let outcomes = append::append_run(&mut conn, &refs, true, false)
        .await
        .unwrap();
    assert_eq!(outcomes.len(), 4);
    // The last run of a batch committed: no transaction is left to commit.
    assert!(sqlx::query("COMMIT").execute(&mut conn).await.is_err());
    assert_eq!(
        incarnations(&mut conn).await,
        [("a".into(), 1), ("b".into(), 2)]
    );

    // An open run leaves the transaction to the caller.
    let run = [
        event("c", "e1", 50),
        event("a", "e1", 10),
        event("d", "e1", 60),
    ];
    let refs: Vec<&NewFeedback> = run.iter().collect();
    append::append_run(&mut conn, &refs, false, false)
        .await
        .unwrap();
    sqlx::query("COMMIT").execute(&mut conn).await.unwrap();
    let new = &incarnations(&mut conn).await[2..];
    assert_eq!(new, [("c".into(), 3), ("d".into(), 4)]);

    // A run whose events all go in is answered from the count alone.
    let run = [event("e", "e1", 70), event("c", "e2", 80)];
    let refs: Vec<&NewFeedback> = run.iter().collect();
    let outcomes = append::append_run(&mut conn, &refs, true, false)
        .await
        .unwrap();
    assert!(outcomes.iter().all(|o| matches!(o, Appended::Created(_))));
    assert_eq!(incarnations(&mut conn).await[4], ("e".into(), 5));
    let stored: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM feedback")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(stored, 6);
}

/// Counting a run's rows must read only the rows it just added, not walk an index.
#[tokio::test]
async fn counting_a_run_reads_only_the_rows_it_added() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _writer) = temp_store(&dir).await;
    let plan = query_plan(&store, append::RUN_START_SQL, append::COUNT_ADDED_SQL).await;
    assert!(
        plan.iter()
            .any(|s| s == "SEARCH main.feedback USING INTEGER PRIMARY KEY (rowid>?)"),
        "{plan:#?}"
    );
    assert!(
        !plan.iter().any(|s| s.starts_with("SCAN feedback")),
        "{plan:#?}"
    );
}

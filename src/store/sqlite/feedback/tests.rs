//! The feedback log's reads, the watermark, the append run and the migration of the marks
//! table, against a real database file.

use sqlx::ConnectOptions;

use super::append;
use super::{PENDING_SQL, UNTRAINED_SQL};
use crate::domain::ids::UserId;
use crate::store::feedback::{LogRead, NewFeedback, StoredFeedback};
use crate::store::sqlite::connection::{MIGRATOR, direct_connection, options};
use crate::store::sqlite::test_support::{event, query_plan, store_at, temp_store};
use crate::store::{Appended, FeedbackLog, Models, Users};

fn untrained(read: &LogRead) -> Vec<(i64, String, i64, i64)> {
    read.events
        .iter()
        .map(|e| (e.seq, e.user_id.to_string(), e.incarnation, e.received_ms))
        .collect()
}

/// The worker's schedule is built from this read alone: it must return every untrained
/// event after a seq, in seq order, with its user's incarnation and receipt time, skip
/// what a gate run covered, and read a long log in bounded pieces without a gap.
#[tokio::test]
async fn the_log_read_returns_untrained_events_in_order_in_bounded_pieces() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _writer) = temp_store(&dir).await;
    for (user, id, ms) in [
        ("a", "e1", 10),
        ("b", "e1", 20),
        ("a", "e2", 30),
        ("c", "e1", 40),
    ] {
        store.append_feedback(event(user, id, ms)).await.unwrap();
    }
    // b's only event was covered by a gate run.
    sqlx::query("INSERT INTO user_state (user_id, trained_through) VALUES ('b', 2)")
        .execute(&store.pool)
        .await
        .unwrap();
    let all = store.untrained_feedback(0, 100).await.unwrap();
    let expected = [
        (1, "a".to_string(), 1, 10),
        (3, "a".to_string(), 1, 30),
        (4, "c".to_string(), 3, 40),
    ];
    assert_eq!(untrained(&all), expected);
    assert_eq!((all.read_through, all.more), (4, false));

    let first = store.untrained_feedback(0, 2).await.unwrap();
    assert_eq!(untrained(&first), expected[..1]);
    assert_eq!((first.read_through, first.more), (2, true));
    let rest = store.untrained_feedback(2, 2).await.unwrap();
    assert_eq!(untrained(&rest), expected[1..]);
    assert_eq!((rest.read_through, rest.more), (4, false));
    let none = store.untrained_feedback(4, 2).await.unwrap();
    assert!(none.events.is_empty());
    assert_eq!((none.read_through, none.more), (4, false));

    // Waiting users are those with an untrained event; the model endpoint agrees.
    assert_eq!(store.pending_retrains().await.unwrap(), 2);
    let a = store
        .user_model(&UserId::parse("a").unwrap())
        .await
        .unwrap();
    assert!(a.unwrap().pending_retrain);
    let b = store
        .user_model(&UserId::parse("b").unwrap())
        .await
        .unwrap();
    assert!(!b.unwrap().pending_retrain);
}

/// A database migrated from the marks table (before migration 0004) keeps its waiting
/// users: the watermark starts at the lowest `trained_through` of a marked user, so the
/// schedule's first read finds every untrained event; without marks it starts at the end.
#[tokio::test]
async fn an_older_database_with_retrain_marks_keeps_its_waiting_users() {
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("0003");
    std::fs::create_dir(&old).unwrap();
    let ours = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations");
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

/// The watermark starts at 0 in a new database and only moves up.
#[tokio::test]
async fn the_retrain_watermark_only_moves_up() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _writer) = temp_store(&dir).await;
    assert_eq!(store.retrain_watermark().await.unwrap(), 0);
    store.advance_retrain_watermark(7).await.unwrap();
    store.advance_retrain_watermark(3).await.unwrap();
    assert_eq!(store.retrain_watermark().await.unwrap(), 7);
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

fn outcome(a: &Appended<StoredFeedback>) -> String {
    match a {
        Appended::Created(f) => format!("created {}/{}", f.user_id, f.event_id),
        Appended::Duplicate(f) => format!("duplicate {}/{}", f.user_id, f.event_id),
        Appended::Conflict(why) => format!("conflict: {why}"),
        Appended::Refused(why) => format!("refused: {why}"),
    }
}

async fn stored_events(conn: &mut sqlx::SqliteConnection) -> Vec<String> {
    sqlx::query_as::<_, (String, String)>("SELECT user_id, event_id FROM feedback ORDER BY seq")
        .fetch_all(conn)
        .await
        .unwrap()
        .into_iter()
        .map(|(user, event)| format!("{user}/{event}"))
        .collect()
}

/// One run's outcomes are those of appending its events one by one, new users are
/// numbered after the counter, and only the events that went in are stored.
#[tokio::test]
async fn a_feedback_run_appends_as_one_by_one_and_stores_only_new_events() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("t.db").display());
    let mut conn = direct_connection(&url).await.unwrap();
    let mut other_fields = event("b", "e1", 20);
    other_fields.fingerprint = [9; 32];
    let mut redeems = event("a", "e2", 30);
    redeems.decision_id = Some("d1".into());
    let mut redeems_again = event("a", "e33", 40);
    redeems_again.decision_id = Some("d1".into());
    let run = [
        event("a", "e1", 10),
        event("b", "e1", 20),
        event("a", "e1", 10),
        redeems,
        redeems_again,
        other_fields,
    ];
    let refs: Vec<&NewFeedback> = run.iter().collect();
    let outcomes = append::append_run(&mut conn, &refs, true, false)
        .await
        .unwrap();
    // The last run of a batch committed: no transaction is left to commit.
    assert!(sqlx::query("COMMIT").execute(&mut conn).await.is_err());
    let got: Vec<String> = outcomes.iter().map(outcome).collect();
    assert_eq!(
        got,
        [
            "created a/e1",
            "created b/e1",
            "duplicate a/e1",
            "created a/e2",
            "conflict: the decision was already redeemed by event e2",
            "conflict: event_id e1 was already stored with other fields",
        ]
    );
    let users: Vec<(String, i64)> =
        sqlx::query_as("SELECT user_id, incarnation FROM users ORDER BY user_id")
            .fetch_all(&mut conn)
            .await
            .unwrap();
    assert_eq!(users, [("a".into(), 1), ("b".into(), 2)]);
    assert_eq!(
        stored_events(&mut conn).await,
        ["a/e1", "b/e1", "a/e2"],
        "refused events store nothing"
    );

    // A new user is numbered after the counter; an open run leaves the transaction to
    // the caller.
    // The refused retry between two new events uses up a seq of its own.
    let run = [
        event("c", "e1", 50),
        event("a", "e1", 10),
        event("d", "e1", 60),
    ];
    let refs: Vec<&NewFeedback> = run.iter().collect();
    let outcomes = append::append_run(&mut conn, &refs, false, false)
        .await
        .unwrap();
    sqlx::query("COMMIT").execute(&mut conn).await.unwrap();
    let got: Vec<String> = outcomes.iter().map(outcome).collect();
    assert_eq!(got, ["created c/e1", "duplicate a/e1", "created d/e1"]);
    assert_eq!(
        stored_events(&mut conn).await,
        ["a/e1", "b/e1", "a/e2", "c/e1", "d/e1"]
    );
    let new: Vec<(String, i64)> = sqlx::query_as(
        "SELECT user_id, incarnation FROM users WHERE user_id IN ('c', 'd') ORDER BY user_id",
    )
    .fetch_all(&mut conn)
    .await
    .unwrap();
    assert_eq!(new, [("c".into(), 3), ("d".into(), 4)]);

    // A run whose events all go in is answered from the count alone.
    let run = [event("e", "e1", 70), event("c", "e2", 80)];
    let refs: Vec<&NewFeedback> = run.iter().collect();
    let outcomes = append::append_run(&mut conn, &refs, true, false)
        .await
        .unwrap();
    let got: Vec<String> = outcomes.iter().map(outcome).collect();
    assert_eq!(got, ["created e/e1", "created c/e2"]);
    let stored: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM feedback WHERE seq > 0")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(stored, 7);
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

/// Feedback on a decision issued before its user was erased is refused in the writer's
/// transaction (so no erasure can slip between a check and the append); one issued after
/// the erasure, or without a decision, is stored.
#[tokio::test]
async fn feedback_on_a_decision_issued_before_an_erasure_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _writer) = temp_store(&dir).await;
    store
        .append_feedback(event("gone", "e1", 10))
        .await
        .unwrap();
    let before = crate::domain::timestamp::Timestamp::unix_ms_now() - 1_000;
    assert!(
        store
            .erase_user(&UserId::parse("gone").unwrap())
            .await
            .unwrap()
    );
    let after = crate::domain::timestamp::Timestamp::unix_ms_now() + 1_000;
    let redeem = |id: &str, issued: i64| NewFeedback {
        issued_ms: Some(issued),
        ..event("gone", id, 20)
    };
    let refused = store.append_feedback(redeem("e2", before)).await.unwrap();
    assert!(
        matches!(refused, Appended::Refused(_)),
        "{}",
        outcome(&refused)
    );
    assert!(
        store.users(None, 10).await.unwrap().is_empty(),
        "not re-created"
    );
    let later = store.append_feedback(redeem("e3", after)).await.unwrap();
    assert_eq!(outcome(&later), "created gone/e3");
    let plain = store
        .append_feedback(event("gone", "e4", 30))
        .await
        .unwrap();
    assert_eq!(outcome(&plain), "created gone/e4");
}

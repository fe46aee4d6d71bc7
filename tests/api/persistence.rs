//! Stopping and starting the server on the same file keeps everything; two servers on one
//! file share it, with one retraining worker between them.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;
use tactician::config::ProcessRole;
use tactician::sim::subjects::PANEL;

use crate::helpers::{TestApp, ctx_json, eventually, session, spawn_app, start, test_settings};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_models_versions_and_pending_retrains_survive_a_restart() {
    let app = spawn_app().await;
    let s = session(&PANEL[0], 3);
    app.post_session("keeper", &s).await;
    let before = app.settled_model("keeper").await;
    // Retrains may have run while the 180 events arrived; the last one is live.
    let live = before["active_version"].as_i64().unwrap();
    let (_, versions) = app.get("/v1/users/keeper/model/versions").await;
    let kept_before = versions["versions"].as_array().unwrap().len();
    let (db_path, dir) = app.stop().await;

    // An API-only process stores feedback but does not retrain it: the mark stays pending.
    let mut api_only = test_settings(&db_path);
    api_only.role = ProcessRole::Api;
    let app = start(api_only, db_path.clone()).await;
    for (i, demo) in s.test_set.iter().take(30).enumerate() {
        let body = json!({"event_id": format!("late-{i}"), "reward": 1,
                          "context": ctx_json(&demo.context), "action": demo.action.as_str()});
        assert_eq!(app.feedback("keeper", body).await.0, StatusCode::CREATED);
    }
    let (_, pending) = app.model("keeper").await;
    assert_eq!(pending["pending_retrain"], true);
    assert_eq!(pending["feedback_events"], 210);
    let d = app
        .decide("keeper", ctx_json(&s.test_set[0].context), false)
        .await;
    assert_eq!(
        d["policy"],
        json!({"source": "personal", "model_version": live})
    );
    let (db_path, _) = app.stop().await;

    // A full process picks the pending mark up.
    let app = start(test_settings(&db_path), db_path).await;
    let after = app.settled_model("keeper").await;
    assert_eq!(after["feedback_events"], 210);
    assert_eq!(after["demonstrations"], 48);
    let (_, versions) = app.get("/v1/users/keeper/model/versions").await;
    let listed = versions["versions"].as_array().unwrap();
    assert_eq!(
        listed.len(),
        kept_before + 1,
        "the pending retrain added one candidate"
    );
    assert!(listed[0]["version"].as_i64().unwrap() > live);
    assert_eq!(listed[0]["feedback_events"], 210);
    let old = listed.iter().find(|v| v["version"] == live).unwrap();
    assert_eq!(old["published"], true);
    let first_reason = after["gate"]["reasons"][0].as_str().unwrap();
    assert!(
        first_reason.starts_with("210 feedback events"),
        "{first_reason}"
    );
    drop(dir);
}

const RETRAINS: &str = "tactician_retrains_total";

/// Waits until `app`'s worker has retrained a user (the population model does not count); the
/// counter moves just after the verdict commits, so a settled model does not mean it has.
async fn until_a_user_retrain(app: &TestApp, whose: &str) {
    eventually(Duration::from_secs(10), whose, || async {
        let all = app.metric(RETRAINS).await;
        let population = app.metric_with(RETRAINS, r#"outcome="population""#).await;
        (all - population >= 1.0).then_some(())
    })
    .await;
}

/// Two full processes on one database, as in a rolling restart's overlap: one worker
/// retrains, the other waits, and takes over when the first process stops.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_processes_on_one_database_retrain_with_one_worker() {
    const ACTIVE: &str = "tactician_worker_active";
    let first = spawn_app().await;
    eventually(Duration::from_secs(10), "the first worker", || async {
        (first.metric(ACTIVE).await == 1.0).then_some(())
    })
    .await;
    let second = start(test_settings(&first.db_path), first.db_path.clone()).await;

    // Feedback through the second process is retrained by the first one's worker.
    let s = session(&PANEL[0], 3);
    second.post_session("shared", &s).await;
    let trained = second.settled_model("shared").await;
    assert_eq!(trained["feedback_events"], 180);
    until_a_user_retrain(&first, "the first worker's retrains").await;
    assert_eq!(
        second.metric(RETRAINS).await,
        0.0,
        "the second worker waits"
    );
    assert_eq!(second.metric(ACTIVE).await, 0.0);

    // Once the first process stops, the second's worker takes over.
    let (_, dir) = first.stop().await;
    eventually(Duration::from_secs(10), "the second worker", || async {
        (second.metric(ACTIVE).await == 1.0).then_some(())
    })
    .await;
    for (i, demo) in s.test_set.iter().take(30).enumerate() {
        let body = json!({"event_id": format!("late-{i}"), "reward": 1,
                          "context": ctx_json(&demo.context), "action": demo.action.as_str()});
        assert_eq!(second.feedback("shared", body).await.0, StatusCode::CREATED);
    }
    let after = second.settled_model("shared").await;
    assert_eq!(after["feedback_events"], 210);
    until_a_user_retrain(&second, "the second worker's retrains").await;
    second.stop().await;
    drop(dir);
}

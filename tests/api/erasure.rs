//! Erasing a user, including while the user's training runs.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;
use tactician::learn::learner::LearnerName;
use tactician::learn::selection::SelectionMethod;
use tactician::sim::subjects::PANEL;

use crate::helpers::{ctx, eventually, session, spawn_app, spawn_app_with};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn erasure_removes_everything_and_is_idempotent() {
    let app = spawn_app().await;
    app.post_session("gone", &session(&PANEL[0], 1)).await;
    let model = app.settled_model("gone").await;
    assert_eq!(model["status"], "active");
    let d = app.decide("gone", ctx(50.0, 30.0, 90.0), false).await;
    assert_eq!(d["policy"]["source"], "personal");

    assert_eq!(app.delete("/v1/users/gone").await, StatusCode::NO_CONTENT);
    assert_eq!(app.model("gone").await.0, StatusCode::NOT_FOUND);
    assert_eq!(
        app.get("/v1/users/gone/model/versions").await.0,
        StatusCode::NOT_FOUND
    );
    let d = app.decide("gone", ctx(50.0, 30.0, 90.0), false).await;
    assert_eq!(d["policy"]["source"], "default");
    assert_eq!(app.get("/v1/users").await.1["users"], json!([]));
    assert_eq!(app.delete("/v1/users/gone").await, StatusCode::NO_CONTENT);
    assert_eq!(
        app.delete("/v1/users/never-existed").await,
        StatusCode::NO_CONTENT
    );

    // The user can start over; old event ids are free again.
    let (status, _) = app
        .feedback("gone", json!({"event_id": "gone-fb-000", "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"}))
        .await;
    assert_eq!(status, StatusCode::CREATED);
    assert_eq!(app.model("gone").await.1["feedback_events"], 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_training_that_runs_during_erasure_cannot_bring_the_user_back() {
    // A stop rule that never holds makes the training run to a long step cap: one run of
    // the paper's learner (no selection, no ensemble), seconds long, so that the erasure
    // lands while it runs and the test does not wait for five folds and eight members.
    let app = spawn_app_with(|a| {
        a.step_cap = 30_000;
        a.stop_sd = 0.0;
        a.learners = tactician::config::LearnerList(vec![LearnerName::Paper]);
        a.model_selection = SelectionMethod::Split;
        a.decisions.exploration = "uniform".to_string();
    })
    .await;
    app.post_session("victim", &session(&PANEL[0], 2)).await;
    eventually(Duration::from_secs(30), "the training to start", || async {
        (app.metric("tactician_trainings_running").await >= 1.0).then_some(())
    })
    .await;
    assert_eq!(app.delete("/v1/users/victim").await, StatusCode::NO_CONTENT);
    eventually(Duration::from_secs(300), "the training to end", || async {
        (app.metric_with("tactician_retrains_total", "outcome=\"user_gone\"")
            .await
            >= 1.0)
            .then_some(())
    })
    .await;
    assert_eq!(app.model("victim").await.0, StatusCode::NOT_FOUND);
    let d = app.decide("victim", ctx(50.0, 30.0, 90.0), false).await;
    assert_eq!(d["policy"]["source"], "default");
}

#[tokio::test]
async fn a_decision_issued_before_an_erasure_cannot_redeem_it_back() {
    let app = spawn_app().await;
    let decision = app.decide("gone", ctx(50.0, 30.0, 90.0), true).await;
    let id = decision["decision_id"].as_str().unwrap().to_string();
    let (status, _) = app
        .feedback(
            "gone",
            json!({"reward": 1, "context": ctx(40.0, 60.0, 80.0), "action": "lane_keep"}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);
    assert_eq!(app.delete("/v1/users/gone").await, StatusCode::NO_CONTENT);
    let (status, body) = app
        .feedback("gone", json!({"decision_id": id, "reward": 1}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert!(
        body["errors"][0]["detail"]
            .as_str()
            .unwrap()
            .contains("erased")
    );
    assert_eq!(
        app.model("gone").await.0,
        StatusCode::NOT_FOUND,
        "not re-created"
    );
    // A decision issued after the erasure is redeemed as usual.
    let fresh = app.decide("gone", ctx(50.0, 30.0, 90.0), true).await;
    let (status, _) = app
        .feedback(
            "gone",
            json!({"decision_id": fresh["decision_id"], "reward": 1}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);
}

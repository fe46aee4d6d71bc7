//! Feedback and demonstrations: idempotency, decision ids, conflicts.

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, spawn_app, spawn_app_with, start, test_settings};

#[tokio::test]
async fn the_same_event_id_with_the_same_fields_is_stored_once_and_other_fields_conflict() {
    let app = spawn_app().await;
    let body = json!({"event_id": "e-1", "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
    let (status, first) = app.feedback("u", body.clone()).await;
    assert_eq!(status, StatusCode::CREATED);
    assert_eq!(first["event_id"], "e-1");
    assert_eq!(first["propensity"], 1.0);
    let (status, again) = app.feedback("u", body.clone()).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(again, first);
    let mut other = body.clone();
    other["reward"] = json!(-1);
    let (status, problem) = app.feedback("u", other).await;
    assert_eq!(status, StatusCode::CONFLICT);
    assert_eq!(problem["status"], 409);
    let (_, model) = app.model("u").await;
    assert_eq!(model["feedback_events"], 1);
    // Event ids are per user.
    let (status, _) = app.feedback("v", body).await;
    assert_eq!(status, StatusCode::CREATED);
}

#[tokio::test]
async fn an_event_id_is_generated_when_absent() {
    let app = spawn_app().await;
    let body = json!({"reward": -1, "context": ctx(40.0, 10.0, 80.0), "action": "lane_change"});
    let (s1, a) = app.feedback("u", body.clone()).await;
    let (s2, b) = app.feedback("u", body).await;
    assert_eq!((s1, s2), (StatusCode::CREATED, StatusCode::CREATED));
    assert_ne!(a["event_id"], b["event_id"]);
    assert_eq!(app.model("u").await.1["feedback_events"], 2);
}

#[tokio::test]
async fn feedback_by_decision_id_carries_the_decision_and_is_redeemed_once() {
    let app = spawn_app().await;
    let d = app.decide("u", ctx(60.0, 40.0, 90.0), true).await;
    assert_eq!(d["propensity"], 0.5);
    assert_eq!(d["explored"], true);
    let id = d["decision_id"].as_str().unwrap();
    let (status, stored) = app
        .feedback("u", json!({"decision_id": id, "reward": 1}))
        .await;
    assert_eq!(status, StatusCode::CREATED, "{stored}");
    assert_eq!(stored["event_id"], id);
    assert_eq!(stored["action"], d["action"]);
    assert_eq!(stored["context"], ctx(60.0, 40.0, 90.0));
    assert_eq!(stored["propensity"], 0.5);
    assert_eq!(stored["policy_source"], "default");
    // Retrying the same redemption is a duplicate; redeeming it again differently is not.
    let (status, _) = app
        .feedback("u", json!({"decision_id": id, "reward": 1}))
        .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = app
        .feedback("u", json!({"decision_id": id, "reward": -1}))
        .await;
    assert_eq!(status, StatusCode::CONFLICT);
    let (status, _) = app
        .feedback(
            "u",
            json!({"decision_id": id, "reward": 1, "event_id": "other"}),
        )
        .await;
    assert_eq!(status, StatusCode::CONFLICT);
    assert_eq!(app.model("u").await.1["feedback_events"], 1);
}

#[tokio::test]
async fn forged_foreign_and_mixed_decision_ids_are_refused() {
    let app = spawn_app().await;
    let d = app.decide("alice", ctx(60.0, 40.0, 90.0), false).await;
    let id = d["decision_id"].as_str().unwrap().to_string();
    let (status, p) = app
        .feedback("bob", json!({"decision_id": id, "reward": 1}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["pointer"], "/decision_id");
    let mut forged = id.clone().into_bytes();
    let last = forged.len() - 3;
    forged[last] = if forged[last] == b'A' { b'B' } else { b'A' };
    let forged = String::from_utf8(forged).unwrap();
    let (status, _) = app
        .feedback("alice", json!({"decision_id": forged, "reward": 1}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    let (status, _) = app
        .feedback(
            "alice",
            json!({"decision_id": "not-a-decision", "reward": 1}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    let both = json!({"decision_id": id, "reward": 1, "context": ctx(1.0, 1.0, 1.0)});
    let (status, p) = app.feedback("alice", both).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["pointer"], "/context");
    // Nothing was stored for anyone.
    assert_eq!(app.model("alice").await.0, StatusCode::NOT_FOUND);
    assert_eq!(app.model("bob").await.0, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn an_expired_decision_id_is_refused() {
    let app = spawn_app_with(|a| a.decision_ttl_secs = 1).await;
    let d = app.decide("u", ctx(60.0, 40.0, 90.0), false).await;
    // The shortest lifetime, which the id has outlived.
    tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
    let (status, p) = app
        .feedback("u", json!({"decision_id": d["decision_id"], "reward": 1}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(
        p["errors"][0]["detail"]
            .as_str()
            .unwrap()
            .contains("expired"),
        "{p}"
    );
}

#[tokio::test]
async fn a_decision_id_stays_valid_across_a_restart() {
    let app = spawn_app().await;
    let d = app.decide("u", ctx(70.0, 50.0, 100.0), false).await;
    let (db_path, dir) = app.stop().await;
    let app = start(test_settings(&db_path), db_path).await;
    let (status, stored) = app
        .feedback("u", json!({"decision_id": d["decision_id"], "reward": -1}))
        .await;
    assert_eq!(status, StatusCode::CREATED, "{stored}");
    assert_eq!(stored["action"], d["action"]);
    drop(dir);
}

#[tokio::test]
async fn demonstrations_are_idempotent_and_counted() {
    let app = spawn_app().await;
    let body = json!({"event_id": "d1", "context": ctx(50.0, 30.0, 90.0), "action": "lane_change"});
    assert_eq!(
        app.demonstration("u", body.clone()).await.0,
        StatusCode::CREATED
    );
    assert_eq!(app.demonstration("u", body.clone()).await.0, StatusCode::OK);
    let mut other = body;
    other["action"] = json!("lane_keep");
    assert_eq!(app.demonstration("u", other).await.0, StatusCode::CONFLICT);
    let (status, model) = app.model("u").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(model["demonstrations"], 1);
    assert_eq!(model["feedback_events"], 0);
    assert_eq!(model["status"], "collecting");
}

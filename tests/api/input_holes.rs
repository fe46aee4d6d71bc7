//! Small holes in what the API takes: coded bodies, ids of dots, -0, control characters in
//! token names, repeated keys, and the retry of a decision redeemed before its id expired.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::helpers::{ctx, spawn_app, spawn_app_with};

#[tokio::test]
async fn a_coded_body_is_refused_with_415() {
    let app = spawn_app().await;
    let body = json!({"context": ctx(50.0, 30.0, 90.0)}).to_string();
    for coding in ["gzip", "br", "identity, gzip"] {
        let r = app
            .client
            .post(app.url("/v1/users/u/decisions"))
            .header("content-type", "application/json")
            .header("content-encoding", coding)
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE, "{coding}");
        let problem: Value = r.json().await.unwrap();
        assert!(
            problem["detail"]
                .as_str()
                .unwrap()
                .contains("Content-Encoding")
        );
    }
    let r = app
        .client
        .post(app.url("/v1/users/u/decisions"))
        .header("content-type", "application/json")
        .header("content-encoding", "identity")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK, "identity is no coding");
}

#[tokio::test]
async fn ids_made_of_dots_only_are_refused() {
    let app = spawn_app().await;
    // Sent as they are: an HTTP client library would resolve the dot segments away.
    for user in ["%2E", "%2E%2E", "...", "%2e."] {
        let body = json!({"context": ctx(50.0, 30.0, 90.0)}).to_string();
        let request = format!(
            "POST /v1/users/{user}/decisions HTTP/1.1\r\nhost: t\r\nconnection: close\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{body}",
            body.len()
        );
        let mut stream = tokio::net::TcpStream::connect(app.address).await.unwrap();
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut answer = String::new();
        stream.read_to_string(&mut answer).await.unwrap();
        assert!(answer.starts_with("HTTP/1.1 422"), "{user}: {answer}");
        assert!(answer.contains(r#""pointer":"/user_id""#), "{answer}");
        assert!(answer.contains("dots only"), "{answer}");
    }
    let (status, body) = app
        .feedback(
            "u",
            json!({"event_id": "..", "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["errors"][0]["pointer"], "/event_id");
    let (status, _) = app
        .feedback(
            "u",
            json!({"event_id": "..a", "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"}),
        )
        .await;
    assert_eq!(
        status,
        StatusCode::CREATED,
        "a dot among other characters is fine"
    );
    // The document says so.
    let (_, doc) = app.get("/openapi.json").await;
    let pattern = doc["components"]["schemas"]["UserId"]["pattern"]
        .as_str()
        .unwrap();
    assert!(!pattern.contains("{1,128}"), "{pattern}");
}

#[tokio::test]
async fn minus_zero_is_stored_as_zero_and_retries_agree() {
    let app = spawn_app().await;
    let send = |rear: &str| {
        let raw = format!(
            r#"{{"event_id": "z1", "reward": 1, "action": "lane_keep",
                 "context": {{"front_gap_m": 50, "rear_gap_m": {rear}, "rear_speed_kph": 90}}}}"#
        );
        app.post_raw("/v1/users/u/feedback", "application/json", raw.into_bytes())
    };
    let (status, _, stored) = send("-0.0").await;
    assert_eq!(status, StatusCode::CREATED);
    let rear = stored["context"]["rear_gap_m"].as_f64().unwrap();
    assert!(rear == 0.0 && rear.is_sign_positive(), "{stored}");
    for again in ["0", "-0", "0.0"] {
        let (status, _, body) = send(again).await;
        assert_eq!(status, StatusCode::OK, "{again}: {body}");
    }
}

#[tokio::test]
async fn token_names_with_control_characters_are_refused() {
    let app = spawn_app().await;
    for name in ["red\u{1b}[31m", "two\nlines", "tab\there"] {
        let (status, body) = app
            .post("/v1/tokens", &json!({"role": "dashboard", "name": name}))
            .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{name:?}: {body}");
        assert_eq!(body["errors"][0]["pointer"], "/name");
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args(["token", "create", "--role", "admin", "--name", "x\u{1b}[2J"])
        .args([
            "--database-url",
            &format!("sqlite://{}", app.db_path.display()),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("control characters"));
}

#[tokio::test]
async fn a_repeated_key_is_refused_naming_it() {
    let app = spawn_app().await;
    let cases = [
        (
            "/v1/users/u/feedback",
            r#"{"reward": 1, "reward": -1, "action": "lane_keep",
                "context": {"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90}}"#,
            "/reward",
        ),
        (
            "/v1/users/u/decisions",
            r#"{"context": {"front_gap_m": 50, "rear_gap_m": 30, "rear_gap_m": 31, "rear_speed_kph": 90}}"#,
            "/context/rear_gap_m",
        ),
        (
            "/v1/decisions/batch",
            r#"{"queries": [{"user_id": "a", "user_id": "b",
                "context": {"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90}}]}"#,
            "/queries/0/user_id",
        ),
    ];
    for (path, raw, pointer) in cases {
        let (status, _, body) = app
            .post_raw(path, "application/json", raw.as_bytes().to_vec())
            .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{path}: {body}");
        assert_eq!(body["errors"][0]["pointer"], pointer, "{body}");
    }
    let (_, users) = app.get("/v1/users").await;
    assert_eq!(users["users"], json!([]), "nothing was stored");
}

#[tokio::test]
async fn a_retry_of_a_redeemed_decision_is_a_retry_after_the_id_expired() {
    let app = spawn_app_with(|a| a.decision_ttl_secs = 1).await;
    let decision = app.decide("u", ctx(50.0, 30.0, 90.0), true).await;
    let id = decision["decision_id"].as_str().unwrap();
    let redeem = json!({"decision_id": id, "reward": 1});
    let (status, first) = app.feedback("u", redeem.clone()).await;
    assert_eq!(status, StatusCode::CREATED);
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let (status, again) = app.feedback("u", redeem).await;
    assert_eq!(status, StatusCode::OK, "{again}");
    assert_eq!(again, first);
    let (status, other) = app
        .feedback("u", json!({"decision_id": id, "reward": -1}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{other}");
    assert!(
        other["errors"][0]["detail"]
            .as_str()
            .unwrap()
            .contains("expired")
    );
}

#[tokio::test]
async fn a_user_of_dots_stored_before_the_rule_stays_readable_and_erasable() {
    let app = spawn_app().await;
    let (status, _) = app
        .feedback(
            "u",
            json!({"reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);
    let (db, dir) = app.stop().await;
    crate::helpers::run_sql(
        &db,
        "INSERT INTO users (user_id, incarnation, created_at)
         VALUES ('...', 99, '2026-01-01T00:00:00.000Z')",
    )
    .await;
    let app = crate::helpers::start(crate::helpers::test_settings(&db), db.clone()).await;
    let (status, users) = app.get("/v1/users").await;
    assert_eq!(status, StatusCode::OK, "{users}");
    assert_eq!(users["users"][0]["user_id"], "...");
    assert_eq!(app.delete("/v1/users/...").await, StatusCode::NO_CONTENT);
    let (_, users) = app.get("/v1/users").await;
    assert_eq!(users["users"].as_array().unwrap().len(), 1, "{users}");
    // New data for such an id is still refused.
    let (status, _) = app
        .post(
            "/v1/users/.../decisions",
            &json!({"context": ctx(50.0, 30.0, 90.0)}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    drop(dir);
}

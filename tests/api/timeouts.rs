//! Timeouts and durations: a request that outlasts the request timeout is answered 503 and
//! counted, and duration settings too large to represent serve normally.

use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, spawn_app_with};

#[tokio::test]
async fn settings_too_large_to_represent_serve_normally_instead_of_failing() {
    let app = spawn_app_with(|a| {
        a.request_timeout_secs = u64::MAX;
        a.decision_ttl_secs = u64::MAX;
        a.population_interval_secs = u64::MAX;
    })
    .await;
    let decision = app.decide("u1", ctx(50.0, 30.0, 90.0), false).await;
    let feedback = json!({"reward": 1, "decision_id": decision["decision_id"]});
    let (status, body) = app.post("/v1/users/u1/feedback", &feedback).await;
    assert_eq!(
        status,
        StatusCode::CREATED,
        "the decision is still valid: {body}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_that_outlasts_the_timeout_is_answered_503_and_counted() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let app = spawn_app_with(|a| a.request_timeout_secs = 1).await;
    // A body that never arrives keeps the handler waiting past the timeout.
    let mut stalled = tokio::net::TcpStream::connect(app.address).await.unwrap();
    stalled
        .write_all(b"POST /v1/users/u/feedback HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{")
        .await
        .unwrap();
    let started = Instant::now();
    let mut answer = Vec::new();
    let mut chunk = [0u8; 4096];
    while !String::from_utf8_lossy(&answer).contains("retry shortly") {
        let n = tokio::time::timeout(Duration::from_secs(10), stalled.read(&mut chunk))
            .await
            .expect("an answer within 10 s")
            .unwrap();
        assert!(
            n > 0,
            "closed without an answer: {:?}",
            String::from_utf8_lossy(&answer)
        );
        answer.extend_from_slice(&chunk[..n]);
    }
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 503"), "{answer}");
    assert!(answer.contains("the request took too long"), "{answer}");
    assert!(
        started.elapsed() >= Duration::from_millis(900),
        "{:?}",
        started.elapsed()
    );
    // Nothing was stored, and the metrics saw the 503 under the route's template.
    let (_, users) = app.get("/v1/users").await;
    assert_eq!(users["users"].as_array().map(Vec::len), Some(0), "{users}");
    let (_, metrics) = app.get_text("/metrics").await;
    assert!(
        metrics.lines().any(|l| l.starts_with(
            "tactician_http_request_duration_seconds_count{method=\"POST\",route=\"/v1/users/{user_id}/feedback\",status=\"503\"} 1"
        )),
        "{metrics}"
    );
}

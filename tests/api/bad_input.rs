//! Bad input gets a clear 4xx problem+json and stores nothing, on either engine.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{TestApp, ctx, on_each_engine};

on_each_engine!(
    bad_bodies_are_refused_with_the_field_named_and_nothing_is_stored,
    malformed_wrong_type_oversized_and_misrouted_requests_get_their_status,
    body_limits_hold_without_a_content_length_and_differ_per_route,
    a_wrong_method_is_a_405_problem_that_names_the_allowed_ones,
    unknown_routes_and_wrong_methods_are_counted_in_metrics,
);

fn good_ctx() -> Value {
    ctx(50.0, 30.0, 90.0)
}

fn with(mut v: Value, pointer: &str, replacement: Value) -> Value {
    *v.pointer_mut(pointer).unwrap() = replacement;
    v
}

fn without(mut v: Value, parent: &str, key: &str) -> Value {
    v.pointer_mut(parent)
        .unwrap()
        .as_object_mut()
        .unwrap()
        .remove(key);
    v
}

async fn bad_bodies_are_refused_with_the_field_named_and_nothing_is_stored(app: TestApp) {
    let decision = json!({"context": good_ctx()});
    let feedback =
        json!({"reward": 1, "context": good_ctx(), "action": "lane_keep", "event_id": "e"});
    let demo = json!({"context": good_ctx(), "action": "lane_keep"});
    let d = "/v1/users/u/decisions";
    let f = "/v1/users/u/feedback";
    let m = "/v1/users/u/demonstrations";
    let cases: Vec<(&str, Value, &str)> = vec![
        (d, json!({}), "/context"),
        (
            d,
            without(decision.clone(), "/context", "rear_gap_m"),
            "/context/rear_gap_m",
        ),
        (
            d,
            with(decision.clone(), "/context/front_gap_m", json!("50")),
            "/context/front_gap_m",
        ),
        (
            d,
            with(decision.clone(), "/context/front_gap_m", json!(-0.1)),
            "/context/front_gap_m",
        ),
        (
            d,
            with(decision.clone(), "/context/rear_gap_m", json!(1000.5)),
            "/context/rear_gap_m",
        ),
        (
            d,
            with(decision.clone(), "/context/rear_speed_kph", json!(401)),
            "/context/rear_speed_kph",
        ),
        (
            d,
            with(decision.clone(), "/context/rear_speed_kph", json!(null)),
            "/context/rear_speed_kph",
        ),
        (
            d,
            with(decision.clone(), "/context/rear_speed_kph", json!([1])),
            "/context/rear_speed_kph",
        ),
        (
            d,
            with(
                decision.clone(),
                "/context",
                json!({"front_gap_m": 1, "rear_gap_m": 1, "rear_speed_kph": 1, "lane": 2}),
            ),
            "/context/lane",
        ),
        (
            d,
            with(decision.clone(), "/context", json!("x")),
            "/context",
        ),
        (
            d,
            json!({"context": good_ctx(), "explore": "yes"}),
            "/explore",
        ),
        (d, json!({"context": good_ctx(), "extra": 1}), "/extra"),
        (d, json!([1, 2]), ""),
        (f, without(feedback.clone(), "", "reward"), "/reward"),
        (f, with(feedback.clone(), "/reward", json!(0)), "/reward"),
        (f, with(feedback.clone(), "/reward", json!("1")), "/reward"),
        (f, with(feedback.clone(), "/reward", json!(2)), "/reward"),
        (
            f,
            with(feedback.clone(), "/action", json!("left")),
            "/action",
        ),
        (f, with(feedback.clone(), "/action", json!(0)), "/action"),
        (f, without(feedback.clone(), "", "action"), "/action"),
        (f, without(feedback.clone(), "", "context"), "/context"),
        (
            f,
            with(feedback.clone(), "/context/rear_gap_m", json!(-3)),
            "/context/rear_gap_m",
        ),
        (
            f,
            with(feedback.clone(), "/event_id", json!("has space")),
            "/event_id",
        ),
        (
            f,
            with(feedback.clone(), "/event_id", json!("x".repeat(129))),
            "/event_id",
        ),
        (
            f,
            with(feedback.clone(), "/event_id", json!(7)),
            "/event_id",
        ),
        (
            f,
            json!({"reward": 1, "event_id": "e", "occurred_at": "yesterday", "context": good_ctx(), "action": "lane_keep"}),
            "/occurred_at",
        ),
        (f, json!({"reward": 1}), ""),
        (m, without(demo.clone(), "", "action"), "/action"),
        (
            m,
            with(demo.clone(), "/context/front_gap_m", json!(true)),
            "/context/front_gap_m",
        ),
        (
            m,
            json!({"context": good_ctx(), "action": "lane_keep", "reward": 1}),
            "/reward",
        ),
    ];
    for (path, body, pointer) in cases {
        let (status, problem) = app.post(path, &body).await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{path} {body}: {problem}"
        );
        assert_eq!(problem["status"], 422);
        assert_eq!(problem["type"], "urn:tactician:problem:validation");
        let pointers: Vec<&str> = problem["errors"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["pointer"].as_str().unwrap())
            .collect();
        assert!(
            pointers.contains(&pointer),
            "{path} {body}: expected {pointer} in {pointers:?}"
        );
    }
    assert_eq!(
        app.get("/v1/users").await.1["users"],
        json!([]),
        "a refused request stored something"
    );
}

async fn malformed_wrong_type_oversized_and_misrouted_requests_get_their_status(app: TestApp) {
    let path = "/v1/users/u/feedback";
    let cases: Vec<(&str, &str, Vec<u8>, StatusCode)> = vec![
        (
            path,
            "application/json",
            b"{".to_vec(),
            StatusCode::BAD_REQUEST,
        ),
        (
            path,
            "application/json",
            b"".to_vec(),
            StatusCode::BAD_REQUEST,
        ),
        (
            path,
            "application/json",
            b"{\"reward\": 1e999}".to_vec(),
            StatusCode::BAD_REQUEST,
        ),
        (
            path,
            "application/json",
            b"{\"reward\": NaN}".to_vec(),
            StatusCode::BAD_REQUEST,
        ),
        (
            path,
            "text/plain",
            b"{}".to_vec(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
        ),
        (path, "", b"{}".to_vec(), StatusCode::UNSUPPORTED_MEDIA_TYPE),
        (
            path,
            "application/json",
            vec![b' '; 70 * 1024],
            StatusCode::PAYLOAD_TOO_LARGE,
        ),
        (
            "/v1/decisions/batch",
            "application/json",
            vec![b' '; 1100 * 1024],
            StatusCode::PAYLOAD_TOO_LARGE,
        ),
        (
            "/v1/users/bad%20id/feedback",
            "application/json",
            b"{}".to_vec(),
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            "/v1/users/%FF/decisions",
            "application/json",
            b"{}".to_vec(),
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            "/v1/nothing",
            "application/json",
            b"{}".to_vec(),
            StatusCode::NOT_FOUND,
        ),
        (
            "/v1/users",
            "application/json",
            b"{}".to_vec(),
            StatusCode::METHOD_NOT_ALLOWED,
        ),
    ];
    for (path, content_type, body, expected) in cases {
        let (status, ct, problem) = app.post_raw(path, content_type, body).await;
        assert_eq!(status, expected, "{path} {content_type}: {problem}");
        assert_eq!(ct, "application/problem+json", "{path}");
        assert_eq!(problem["status"], expected.as_u16());
        assert!(problem["detail"].as_str().is_some_and(|d| !d.is_empty()));
    }
    let long_user = format!("/v1/users/{}/model", "a".repeat(129));
    assert_eq!(
        app.get(&long_user).await.0,
        StatusCode::UNPROCESSABLE_ENTITY
    );
    for query in [
        "/v1/users?limit=0",
        "/v1/users?limit=501",
        "/v1/users?limit=x",
        "/v1/users?cursor=a%20b",
        "/v1/evaluation?users=a,a",
        "/v1/evaluation?users=a,,b",
    ] {
        let (status, problem) = app.get(query).await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{query}: {problem}"
        );
    }
    assert_eq!(app.get("/v1/users").await.1["users"], json!([]));
}

/// Sends `body` with chunked transfer encoding (no Content-Length, so the limit can only be
/// found while reading) and returns the status line.
fn post_chunked(app: &TestApp, path: &str, body: &[u8]) -> String {
    use std::io::{BufRead, BufReader, Write};
    let mut stream = std::net::TcpStream::connect(app.address).unwrap();
    write!(
        stream,
        "POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    for chunk in body.chunks(8 * 1024) {
        // The server may answer and close before the last chunks; that is the point.
        if write!(stream, "{:x}\r\n", chunk.len()).is_err()
            || stream.write_all(chunk).is_err()
            || stream.write_all(b"\r\n").is_err()
        {
            break;
        }
    }
    let _ = stream.write_all(b"0\r\n\r\n");
    let mut status = String::new();
    BufReader::new(stream).read_line(&mut status).unwrap();
    status
}

async fn body_limits_hold_without_a_content_length_and_differ_per_route(app: TestApp) {
    let over_default = vec![b' '; 70 * 1024];
    let status =
        tokio::task::block_in_place(|| post_chunked(&app, "/v1/users/u/decisions", &over_default));
    assert!(status.starts_with("HTTP/1.1 413"), "{status}");
    // The batch route allows 1 MiB: the same body is read, and refused as malformed JSON.
    let status =
        tokio::task::block_in_place(|| post_chunked(&app, "/v1/decisions/batch", &over_default));
    assert!(status.starts_with("HTTP/1.1 400"), "{status}");
    let over_batch = vec![b' '; 1100 * 1024];
    let status =
        tokio::task::block_in_place(|| post_chunked(&app, "/v1/decisions/batch", &over_batch));
    assert!(status.starts_with("HTTP/1.1 413"), "{status}");
    assert!(
        app.get("/v1/users").await.1["users"]
            .as_array()
            .unwrap()
            .is_empty()
    );
}

async fn a_wrong_method_is_a_405_problem_that_names_the_allowed_ones(app: TestApp) {
    let r = app.client.put(app.url("/v1/tokens")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::METHOD_NOT_ALLOWED);
    let allow = r.headers()["allow"].to_str().unwrap().to_string();
    assert!(allow.contains("GET") && allow.contains("POST"), "{allow}");
    assert_eq!(r.headers()["content-type"], "application/problem+json");
}

async fn unknown_routes_and_wrong_methods_are_counted_in_metrics(app: TestApp) {
    let requests = |labels: &'static str| {
        app.metric_with("tactician_http_request_duration_seconds_count", labels)
    };
    assert_eq!(requests(r#"status="404""#).await, 0.0);
    for _ in 0..2 {
        let (status, _) = app.get("/v1/nothing-here").await;
        assert_eq!(status, StatusCode::NOT_FOUND);
    }
    let r = app.client.put(app.url("/v1/tokens")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(
        requests(r#"method="GET",route="unmatched",status="404""#).await,
        2.0
    );
    assert_eq!(
        requests(r#"method="PUT",route="/v1/tokens",status="405""#).await,
        1.0
    );
}

//! The decision endpoints.

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, spawn_app};

#[tokio::test]
async fn a_user_with_no_data_gets_the_default_and_is_not_created() {
    let app = spawn_app().await;
    let d = app.decide("nobody", ctx(50.0, 30.0, 90.0), false).await;
    assert_eq!(d["action"], "lane_keep");
    assert!(d["scores"].is_null());
    assert_eq!(d["propensity"], 1.0);
    assert_eq!(
        d["policy"],
        json!({"source": "default", "model_version": null})
    );
    assert_eq!(app.model("nobody").await.0, StatusCode::NOT_FOUND);
    let (_, users) = app.get("/v1/users").await;
    assert_eq!(users["users"], json!([]));
}

#[tokio::test]
async fn exploring_picks_both_arms_with_propensity_one_half() {
    let app = spawn_app().await;
    let mut seen = std::collections::HashSet::new();
    for _ in 0..40 {
        let d = app.decide("u", ctx(50.0, 30.0, 90.0), true).await;
        assert_eq!(d["propensity"], 0.5);
        seen.insert(d["action"].as_str().unwrap().to_string());
    }
    assert_eq!(seen.len(), 2, "40 explored decisions all took one arm");
}

#[tokio::test]
async fn the_batch_answers_in_order_and_one_bad_query_rejects_it_whole() {
    let app = spawn_app().await;
    let queries: Vec<_> = (0..5)
        .map(|i| json!({"user_id": format!("u{i}"), "context": ctx(50.0, 30.0, 90.0)}))
        .collect();
    let (status, body) = app
        .post("/v1/decisions/batch", &json!({"queries": queries}))
        .await;
    assert_eq!(status, StatusCode::OK);
    let users: Vec<_> = body["decisions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["user_id"].clone())
        .collect();
    assert_eq!(users, ["u0", "u1", "u2", "u3", "u4"]);
    let (status, body) = app
        .post("/v1/decisions/batch", &json!({"queries": []}))
        .await;
    assert_eq!((status, body), (StatusCode::OK, json!({"decisions": []})));

    let mut bad = queries.clone();
    bad[3]["context"]["rear_gap_m"] = json!(-5);
    let (status, p) = app
        .post("/v1/decisions/batch", &json!({"queries": bad}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["pointer"], "/queries/3/context/rear_gap_m");
    let too_many: Vec<_> = (0..1001).map(|_| queries[0].clone()).collect();
    let (status, p) = app
        .post("/v1/decisions/batch", &json!({"queries": too_many}))
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
}

#[tokio::test]
async fn decisions_and_requests_are_counted_by_source_route_and_status() {
    let app = spawn_app().await;
    for user in ["a", "b"] {
        app.decide(user, ctx(50.0, 30.0, 90.0), false).await;
    }
    let queries: Vec<_> = ["a", "b", "c"]
        .iter()
        .map(|u| json!({"user_id": u, "context": ctx(50.0, 30.0, 90.0)}))
        .collect();
    let (status, _) = app
        .post("/v1/decisions/batch", &json!({ "queries": queries }))
        .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = app.post("/v1/users/a/decisions", &json!({})).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    let by = |labels: &'static str| app.metric_with("tactician_decisions_total", labels);
    assert_eq!(by(r#"source="default""#).await, 5.0);
    assert_eq!(by(r#"source="personal""#).await, 0.0);
    let requests = |labels: &'static str| {
        app.metric_with("tactician_http_request_duration_seconds_count", labels)
    };
    let decisions = r#"route="/v1/users/{user_id}/decisions""#;
    assert_eq!(requests(decisions).await, 3.0);
    // The route's first success holds its series; later ones and other statuses still count.
    assert_eq!(
        requests(r#"route="/v1/users/{user_id}/decisions",status="200""#).await,
        2.0
    );
    assert_eq!(
        app.metric_with(
            "tactician_http_request_duration_seconds_count",
            r#"status="422""#
        )
        .await,
        1.0
    );
    assert_eq!(
        requests(r#"route="/v1/decisions/batch",status="200""#).await,
        1.0
    );
}

//! The HTTP ceiling for the decision benchmark: a bare axum route that parses the same
//! decision JSON and answers a constant, with nothing else in the way. The load scripts
//! compare `POST /v1/users/{user_id}/decisions` against it in the same run.
//!
//! `cargo run --release --example ceiling -- 127.0.0.1:0` prints `listening <address>`.

use axum::Json;
use axum::extract::Path;
use axum::routing::post;
use serde::Deserialize;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[expect(dead_code, reason = "parsed for the cost of parsing, then dropped")]
struct Context {
    front_gap_m: f64,
    rear_gap_m: f64,
    rear_speed_kph: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[expect(dead_code, reason = "parsed for the cost of parsing, then dropped")]
struct DecisionRequest {
    context: Context,
    #[serde(default)]
    explore: bool,
}

const ANSWER: &str = r#"{"decision_id":"AQAAAZ0000000000000000000000000000000000000000000000000000000000000000000000000000000000","user_id":"u","action":"lane_keep","scores":{"lane_change":0.25,"lane_keep":0.75},"propensity":1.0,"explored":false,"policy":{"source":"personal","model_version":1}}"#;

async fn decide(
    Path(_user): Path<String>,
    Json(_body): Json<DecisionRequest>,
) -> ([(&'static str, &'static str); 1], &'static str) {
    ([("content-type", "application/json")], ANSWER)
}

#[tokio::main]
async fn main() -> std::io::Result<()> {
    let address = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:0".into());
    let listener = tokio::net::TcpListener::bind(&address).await?;
    println!("listening {}", listener.local_addr()?);
    let app = axum::Router::new().route("/v1/users/{user_id}/decisions", post(decide));
    axum::serve(listener, app).await
}

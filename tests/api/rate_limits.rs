//! Rate limits: a token over its per-second limit gets 429 with `Retry-After`.

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{create_token, spawn_app_with};

#[tokio::test]
async fn a_token_over_its_rate_limit_gets_429_with_retry_after() {
    let app = spawn_app_with(|a| a.rate_limit_per_second = 3).await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin"})).await;
    let mut limited = None;
    for _ in 0..20 {
        let r = app
            .client
            .get(app.url("/v1/users"))
            .bearer_auth(&admin)
            .send()
            .await
            .unwrap();
        if r.status() == StatusCode::TOO_MANY_REQUESTS {
            limited = Some(r);
            break;
        }
    }
    let r = limited.expect("20 requests at once never hit a limit of 3 per second");
    assert_eq!(r.headers()["retry-after"], "1");
    assert_eq!(r.headers()["content-type"], "application/problem+json");
}

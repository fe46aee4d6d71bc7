//! CORS: preflights are answered only for the configured origins, and none by default.

use reqwest::Method;

use crate::helpers::{spawn_app, spawn_app_with};

#[tokio::test]
async fn only_the_configured_origins_are_allowed_and_cors_is_off_by_default() {
    let app = spawn_app_with(|a| a.cors_allowed_origins = vec!["https://hmi.example".into()]).await;
    let preflight = |origin: &'static str| {
        app.client
            .request(Method::OPTIONS, app.url("/v1/users/u/feedback"))
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .header(
                "access-control-request-headers",
                "authorization,content-type",
            )
            .send()
    };
    let allowed = preflight("https://hmi.example").await.unwrap();
    assert_eq!(
        allowed.headers()["access-control-allow-origin"],
        "https://hmi.example"
    );
    let denied = preflight("https://evil.example").await.unwrap();
    assert!(
        denied
            .headers()
            .get("access-control-allow-origin")
            .is_none()
    );
    let plain = spawn_app().await;
    let r = plain
        .client
        .get(plain.url("/healthz"))
        .header("origin", "https://hmi.example")
        .send()
        .await
        .unwrap();
    assert!(
        r.headers().get("access-control-allow-origin").is_none(),
        "no CORS by default"
    );
}

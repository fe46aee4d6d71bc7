//! The committed OpenAPI document is the one the code generates and the one the server
//! serves, and every operation in it is routed.
//!
//! `UPDATE_OPENAPI=1 cargo test openapi` rewrites the committed file.

use reqwest::StatusCode;
use serde_json::Value;

use crate::helpers::spawn_app;

const COMMITTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json");

#[test]
fn the_committed_document_matches_the_code() {
    let generated = tactician::http::openapi_json();
    if std::env::var_os("UPDATE_OPENAPI").is_some() {
        std::fs::write(COMMITTED, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(COMMITTED).unwrap();
    assert!(
        committed == generated,
        "openapi/openapi.json is stale: run UPDATE_OPENAPI=1 cargo test openapi"
    );
    let doc: Value = serde_json::from_str(&committed).unwrap();
    assert_eq!(doc["openapi"], "3.1.0");
}

#[tokio::test]
async fn the_server_serves_the_committed_document_and_routes_every_operation() {
    let app = spawn_app().await;
    let (status, served) = app.get_text("/openapi.json").await;
    assert_eq!(status, StatusCode::OK);
    let committed = std::fs::read_to_string(COMMITTED).unwrap();
    assert_eq!(served, committed);
    let doc: Value = serde_json::from_str(&committed).unwrap();
    let paths = doc["paths"].as_object().unwrap();
    assert_eq!(paths.len(), 17, "{:?}", paths.keys().collect::<Vec<_>>());
    for path in paths.keys() {
        assert!(
            tactician::http::route_templates().contains(&path.as_str()),
            "{path} has no metrics label"
        );
    }
    for (path, ops) in paths {
        let concrete = path
            .replace("{user_id}", "openapi-probe")
            .replace("{id}", "openapi-probe");
        for method in ops.as_object().unwrap().keys() {
            let m = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
            let mut request = app.client.request(m, app.url(&concrete));
            if method == "post" || method == "put" {
                request = request
                    .header("content-type", "application/json")
                    .body("{}");
            }
            let response = request.send().await.unwrap();
            let status = response.status();
            let body: Value = response.json().await.unwrap_or(Value::Null);
            let unrouted = body["detail"]
                .as_str()
                .is_some_and(|d| d.starts_with("no route for"));
            assert!(!unrouted, "{method} {path} is documented but not routed");
            assert_ne!(status, StatusCode::METHOD_NOT_ALLOWED, "{method} {path}");
            assert!(!status.is_server_error(), "{method} {path}: {status}");
        }
    }
}

//! Authentication state over time: once a database has held a token it is never served
//! without one; the environment admin token is in force exactly while its variable is set;
//! an erasure refuses the user's tokens at once; settings that cannot work are refused
//! before the database is touched.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;
use tactician::auth::registry::REFRESH_INTERVAL;

use crate::helpers::{create_token, ctx, spawn_app, spawn_app_with, start, test_settings};

const ADMIN: &str = "env-admin-secret-0001";

/// Long enough for every server to have re-read the tokens after a change.
const SETTLED: Duration = Duration::from_millis(3 * REFRESH_INTERVAL.as_millis() as u64);

#[tokio::test]
async fn revoking_the_last_token_leaves_authentication_on() {
    let app = spawn_app().await;
    assert_eq!(
        app.get("/v1/users").await.0,
        StatusCode::OK,
        "open at first"
    );
    let (id, secret) = create_token(&app, None, json!({"role": "admin"})).await;
    tokio::time::sleep(SETTLED).await;
    assert_eq!(app.get("/v1/users").await.0, StatusCode::UNAUTHORIZED);
    let revoked = app
        .client
        .delete(app.url(&format!("/v1/tokens/{id}")))
        .bearer_auth(&secret)
        .send()
        .await
        .unwrap();
    assert_eq!(revoked.status(), StatusCode::NO_CONTENT);
    tokio::time::sleep(SETTLED).await;
    assert_eq!(
        app.get("/v1/users").await.0,
        StatusCode::UNAUTHORIZED,
        "no token is active, and the server stays closed"
    );
    // A restart on the same database stays closed too.
    let (db, dir) = app.stop().await;
    let again = start(test_settings(&db), db).await;
    assert_eq!(again.get("/v1/users").await.0, StatusCode::UNAUTHORIZED);
    drop(dir);
}

#[tokio::test]
async fn erasing_a_user_refuses_their_hmi_tokens_at_once() {
    let app = spawn_app_with(|a| a.admin_token = Some(ADMIN.into())).await;
    let (_, hmi) = create_token(
        &app,
        Some(ADMIN),
        json!({"role": "hmi", "user_id": "car-1"}),
    )
    .await;
    let feedback = json!({"reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
    let post = |body: serde_json::Value| {
        app.client
            .post(app.url("/v1/users/car-1/feedback"))
            .bearer_auth(&hmi)
            .json(&body)
            .send()
    };
    assert_eq!(
        post(feedback.clone()).await.unwrap().status(),
        StatusCode::CREATED
    );
    let erased = app
        .client
        .delete(app.url("/v1/users/car-1"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(erased.status(), StatusCode::NO_CONTENT);
    assert_eq!(
        post(feedback).await.unwrap().status(),
        StatusCode::UNAUTHORIZED,
        "refused by the very next request, not after a refresh"
    );
    let (status, _) = app.get_with("/v1/users/car-1/model", ADMIN).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "nothing re-created the user");
}

#[tokio::test]
async fn the_environment_token_is_in_force_exactly_while_its_variable_is_set() {
    let app = spawn_app_with(|a| a.admin_token = Some(ADMIN.into())).await;
    let (_, other_admin) = create_token(&app, Some(ADMIN), json!({"role": "admin"})).await;
    let revoked = app
        .client
        .delete(app.url("/v1/tokens/env-admin"))
        .bearer_auth(&other_admin)
        .send()
        .await
        .unwrap();
    assert_eq!(revoked.status(), StatusCode::NO_CONTENT);

    // The same value at the next start: still revoked.
    let (db, dir) = app.stop().await;
    let mut args = test_settings(&db);
    args.admin_token = Some(ADMIN.into());
    let app = start(args, db.clone()).await;
    assert_eq!(
        app.get_with("/v1/users", ADMIN).await.0,
        StatusCode::UNAUTHORIZED
    );

    // A new value is in force.
    let fresh = "env-admin-secret-0002";
    app.stop().await;
    let mut args = test_settings(&db);
    args.admin_token = Some(fresh.into());
    let app = start(args, db.clone()).await;
    assert_eq!(app.get_with("/v1/users", fresh).await.0, StatusCode::OK);

    // A start without the variable revokes it.
    app.stop().await;
    let app = start(test_settings(&db), db.clone()).await;
    assert_eq!(
        app.get_with("/v1/users", fresh).await.0,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        app.get_with("/v1/users", &other_admin).await.0,
        StatusCode::OK
    );
    app.stop().await;
    drop(dir);
}

#[tokio::test]
async fn settings_that_cannot_work_are_refused_before_a_database_is_made() {
    type Tweak = Box<dyn Fn(&mut tactician::config::ServeArgs)>;
    let no_auth: [(&str, Tweak); 4] = [
        (
            "16 spaces",
            Box::new(|a| a.admin_token = Some(" ".repeat(16))),
        ),
        (
            "non-ASCII",
            Box::new(|a| a.admin_token = Some("é".repeat(16))),
        ),
        (
            "too short",
            Box::new(|a| a.admin_token = Some("short".into())),
        ),
        ("ttl 0", Box::new(|a| a.decision_ttl_secs = 0)),
    ];
    for (what, tweak) in no_auth {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("t.db");
        let mut args = test_settings(&db);
        tweak(&mut args);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let ran = tactician::app::run(args, listener, Default::default()).await;
        assert!(
            matches!(ran, Err(tactician::app::AppError::Settings(_))),
            "{what}: {ran:?}"
        );
        assert!(!db.exists(), "{what}: the refused start made a database");
    }
}

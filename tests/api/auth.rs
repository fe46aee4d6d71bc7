//! Authentication and roles: every endpoint × every role, hmi binding (however the path
//! spells the user), bad authorization headers, token revocation by the API and the CLI, the
//! CLI's token commands, the admin token from the environment, and the secure default of
//! refusing a non-loopback address without tokens.

use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

use crate::helpers::{
    TestApp, create_token, ctx, eventually, spawn_app, spawn_app_with, test_settings,
};

async fn call(
    app: &TestApp,
    method: &Method,
    path: &str,
    body: Option<&Value>,
    token: Option<&str>,
) -> StatusCode {
    let mut r = app.client.request(method.clone(), app.url(path));
    if let Some(b) = body {
        r = r.json(b);
    }
    if let Some(t) = token {
        r = r.bearer_auth(t);
    }
    r.send().await.unwrap().status()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_endpoint_allows_exactly_the_roles_of_the_table() {
    let app = spawn_app().await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin", "name": "root"})).await;
    let (_, fleet) = create_token(&app, Some(&admin), json!({"role": "fleet"})).await;
    let (_, hmi) = create_token(&app, Some(&admin), json!({"role": "hmi", "user_id": "u1"})).await;
    let (_, dashboard) = create_token(&app, Some(&admin), json!({"role": "dashboard"})).await;
    let roles = [
        ("fleet", &fleet),
        ("hmi", &hmi),
        ("dashboard", &dashboard),
        ("admin", &admin),
    ];

    let decision = json!({"context": ctx(50.0, 30.0, 90.0)});
    let feedback = json!({"reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
    let demo = json!({"context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
    let batch = json!({"queries": [{"user_id": "u1", "context": ctx(50.0, 30.0, 90.0)}]});
    let new_token = json!({"role": "fleet"});
    let (post, get, delete) = (Method::POST, Method::GET, Method::DELETE);
    // (method, path, body, roles allowed)
    let table: Vec<(&Method, &str, Option<&Value>, &[&str])> = vec![
        (
            &post,
            "/v1/users/u1/decisions",
            Some(&decision),
            &["fleet", "hmi", "admin"],
        ),
        (
            &post,
            "/v1/users/u2/decisions",
            Some(&decision),
            &["fleet", "admin"],
        ),
        (
            &post,
            "/v1/decisions/batch",
            Some(&batch),
            &["fleet", "admin"],
        ),
        (
            &post,
            "/v1/users/u1/feedback",
            Some(&feedback),
            &["hmi", "admin"],
        ),
        (&post, "/v1/users/u2/feedback", Some(&feedback), &["admin"]),
        (
            &post,
            "/v1/users/u1/demonstrations",
            Some(&demo),
            &["hmi", "admin"],
        ),
        (
            &post,
            "/v1/users/u2/demonstrations",
            Some(&demo),
            &["admin"],
        ),
        (
            &get,
            "/v1/users/u1/model",
            None,
            &["hmi", "dashboard", "admin"],
        ),
        (&get, "/v1/users/u2/model", None, &["dashboard", "admin"]),
        (
            &get,
            "/v1/users/u1/model/versions",
            None,
            &["dashboard", "admin"],
        ),
        (&get, "/v1/users", None, &["dashboard", "admin"]),
        (&get, "/v1/population/model", None, &["dashboard", "admin"]),
        (&get, "/v1/evaluation", None, &["dashboard", "admin"]),
        (&get, "/metrics", None, &["dashboard", "admin"]),
        (&delete, "/v1/users/u3", None, &["admin"]),
        (&get, "/v1/tokens", None, &["admin"]),
        (&post, "/v1/tokens", Some(&new_token), &["admin"]),
        (&delete, "/v1/tokens/000000000000", None, &["admin"]),
    ];
    for (method, path, body, allowed) in &table {
        assert_eq!(
            call(&app, method, path, *body, None).await,
            StatusCode::UNAUTHORIZED,
            "{method} {path} without a token"
        );
        for (role, token) in &roles {
            let status = call(&app, method, path, *body, Some(token)).await;
            if allowed.contains(role) {
                assert!(
                    status != StatusCode::UNAUTHORIZED && status != StatusCode::FORBIDDEN,
                    "{role} {method} {path}: {status}"
                );
                assert!(
                    !status.is_server_error(),
                    "{role} {method} {path}: {status}"
                );
            } else {
                assert_eq!(status, StatusCode::FORBIDDEN, "{role} {method} {path}");
            }
        }
    }
    for public in ["/healthz", "/readyz", "/openapi.json"] {
        assert_eq!(
            call(&app, &get, public, None, None).await,
            StatusCode::OK,
            "{public}"
        );
    }
    // The hmi token's writes landed for u1 only.
    let (_, model) = app.get_with("/v1/users/u1/model", &admin).await;
    assert_eq!(model["feedback_events"], 2, "hmi and admin each posted one");
}

#[tokio::test]
async fn a_percent_encoded_user_id_names_the_same_user_to_the_guard_and_the_handler() {
    let app = spawn_app().await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin", "name": "root"})).await;
    let (_, hmi) = create_token(&app, Some(&admin), json!({"role": "hmi", "user_id": "u1"})).await;
    let feedback = json!({"reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
    let post = Method::POST;
    // "%75%31" is "u1": the token's own user, however the path spells it.
    for path in ["/v1/users/%75%31/feedback", "/v1/users/u%31/feedback"] {
        assert_eq!(
            call(&app, &post, path, Some(&feedback), Some(&hmi)).await,
            StatusCode::CREATED,
            "{path}"
        );
    }
    // "%75%32" is "u2": another user's, refused.
    assert_eq!(
        call(
            &app,
            &post,
            "/v1/users/%75%32/feedback",
            Some(&feedback),
            Some(&hmi)
        )
        .await,
        StatusCode::FORBIDDEN
    );
    let (_, model) = app.get_with("/v1/users/u1/model", &admin).await;
    assert_eq!(model["feedback_events"], 2, "both landed for u1");
    let answer = app
        .client
        .post(app.url("/v1/users/%75%31/decisions"))
        .bearer_auth(&admin)
        .json(&json!({"context": ctx(50.0, 30.0, 90.0)}))
        .send()
        .await
        .unwrap();
    assert_eq!(answer.status(), StatusCode::OK);
    let decision: Value = answer.json().await.unwrap();
    assert_eq!(decision["user_id"], "u1");
}

#[tokio::test]
async fn bad_authorization_headers_are_refused_with_a_bearer_challenge() {
    let app = spawn_app().await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin"})).await;
    for header in [
        "",
        "Bearer",
        "Bearer ",
        "Basic dXNlcjpwYXNz",
        &format!("Token {admin}"),
        "Bearer tct_000000000000_nope",
        &format!("Bearer {}x", admin),
        "Bearer \u{7f}",
    ] {
        let r = app
            .client
            .get(app.url("/v1/users"))
            .header("authorization", header)
            .send()
            .await;
        let Ok(r) = r else { continue };
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{header:?}");
        assert_eq!(r.headers()["www-authenticate"], "Bearer");
        assert_eq!(r.headers()["content-type"], "application/problem+json");
    }
    let ok = app
        .client
        .get(app.url("/v1/users"))
        .header("authorization", format!("bearer  {admin} "))
        .send()
        .await
        .unwrap();
    assert_eq!(
        ok.status(),
        StatusCode::OK,
        "the scheme is case-insensitive"
    );
}

#[tokio::test]
async fn a_token_revoked_by_the_api_or_by_another_process_is_refused_within_a_second() {
    let app = spawn_app().await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin"})).await;
    let (id, fleet) = create_token(&app, Some(&admin), json!({"role": "fleet"})).await;
    let decide = json!({"context": ctx(50.0, 30.0, 90.0)});
    assert_eq!(
        call(
            &app,
            &Method::POST,
            "/v1/users/a/decisions",
            Some(&decide),
            Some(&fleet)
        )
        .await,
        StatusCode::OK
    );
    assert_eq!(
        call(
            &app,
            &Method::DELETE,
            &format!("/v1/tokens/{id}"),
            None,
            Some(&admin)
        )
        .await,
        StatusCode::NO_CONTENT
    );
    assert_eq!(
        call(
            &app,
            &Method::POST,
            "/v1/users/a/decisions",
            Some(&decide),
            Some(&fleet)
        )
        .await,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        call(
            &app,
            &Method::DELETE,
            "/v1/tokens/ffffffffffff",
            None,
            Some(&admin)
        )
        .await,
        StatusCode::NOT_FOUND
    );

    // The CLI, as another process, on the same database file.
    let (id2, fleet2) = create_token(&app, Some(&admin), json!({"role": "fleet"})).await;
    assert_eq!(
        call(
            &app,
            &Method::POST,
            "/v1/users/a/decisions",
            Some(&decide),
            Some(&fleet2)
        )
        .await,
        StatusCode::OK
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args([
            "token",
            "revoke",
            &id2,
            "--database-url",
            &format!("sqlite://{}", app.db_path.display()),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let revoked_at = Instant::now();
    eventually(
        Duration::from_secs(1),
        "the CLI revocation to take effect",
        || async {
            (call(
                &app,
                &Method::POST,
                "/v1/users/a/decisions",
                Some(&decide),
                Some(&fleet2),
            )
            .await
                == StatusCode::UNAUTHORIZED)
                .then_some(())
        },
    )
    .await;
    assert!(revoked_at.elapsed() <= Duration::from_secs(1));
}

#[tokio::test]
async fn the_cli_creates_and_lists_tokens_and_erasure_revokes_the_users_hmi_tokens() {
    let app = spawn_app().await;
    let url = format!("sqlite://{}", app.db_path.display());
    let bin = env!("CARGO_BIN_EXE_tactician");
    let out = std::process::Command::new(bin)
        .args([
            "token",
            "create",
            "--role",
            "hmi",
            "--user",
            "car-9",
            "--name",
            "car 9",
            "--database-url",
            &url,
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let hmi = text
        .lines()
        .find_map(|l| l.strip_prefix("token: "))
        .unwrap()
        .trim()
        .to_string();
    let refused = std::process::Command::new(bin)
        .args(["token", "create", "--role", "hmi", "--database-url", &url])
        .output()
        .unwrap();
    assert!(!refused.status.success(), "an hmi token needs a user");
    let (_, admin) = {
        let out = std::process::Command::new(bin)
            .args(["token", "create", "--role", "admin", "--database-url", &url])
            .output()
            .unwrap();
        let text = String::from_utf8(out.stdout).unwrap();
        (
            (),
            text.lines()
                .find_map(|l| l.strip_prefix("token: "))
                .unwrap()
                .trim()
                .to_string(),
        )
    };
    let listed = std::process::Command::new(bin)
        .args(["token", "list", "--database-url", &url])
        .output()
        .unwrap();
    let listed = String::from_utf8(listed.stdout).unwrap();
    assert!(
        listed.contains("car-9") && !listed.contains(&hmi),
        "{listed}"
    );

    let feedback = json!({"reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
    eventually(
        Duration::from_secs(1),
        "the CLI's tokens to be seen",
        || async {
            (call(
                &app,
                &Method::POST,
                "/v1/users/car-9/feedback",
                Some(&feedback),
                Some(&hmi),
            )
            .await
                == StatusCode::CREATED)
                .then_some(())
        },
    )
    .await;
    assert_eq!(
        call(&app, &Method::DELETE, "/v1/users/car-9", None, Some(&admin)).await,
        StatusCode::NO_CONTENT
    );
    eventually(
        Duration::from_secs(1),
        "erasure to revoke the hmi token",
        || async {
            (call(
                &app,
                &Method::POST,
                "/v1/users/car-9/feedback",
                Some(&feedback),
                Some(&hmi),
            )
            .await
                == StatusCode::UNAUTHORIZED)
                .then_some(())
        },
    )
    .await;
    let (_, tokens) = app.get_with("/v1/tokens", &admin).await;
    let car = tokens["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["user_id"] == "car-9")
        .unwrap();
    assert!(car["revoked_at"].is_string());
    assert!(car.get("secret_hash").is_none() && car.get("token").is_none());
}

#[tokio::test]
async fn the_admin_token_from_the_environment_works_and_short_ones_are_refused() {
    let app = spawn_app_with(|a| a.admin_token = Some("container-admin-secret-1".into())).await;
    assert_eq!(
        call(&app, &Method::GET, "/v1/users", None, None).await,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        call(
            &app,
            &Method::GET,
            "/v1/users",
            None,
            Some("container-admin-secret-1")
        )
        .await,
        StatusCode::OK
    );
    assert_eq!(
        call(
            &app,
            &Method::GET,
            "/v1/users",
            None,
            Some("container-admin-secret-2")
        )
        .await,
        StatusCode::UNAUTHORIZED
    );

    let dir = tempfile::tempdir().unwrap();
    let mut args = test_settings(&dir.path().join("t.db"));
    args.admin_token = Some("short".into());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let result =
        tactician::app::run(args, listener, tokio_util::sync::CancellationToken::new()).await;
    assert!(result.is_err());
}

#[tokio::test]
async fn without_tokens_the_server_refuses_a_non_loopback_address_unless_told_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = test_settings(&dir.path().join("t.db"));
    args.listen = "0.0.0.0:0".parse().unwrap();
    let listener = tokio::net::TcpListener::bind(args.listen).await.unwrap();
    let err = tactician::app::run(
        args.clone(),
        listener,
        tokio_util::sync::CancellationToken::new(),
    )
    .await
    .unwrap_err();
    assert!(err.to_string().contains("without API tokens"), "{err}");

    args.allow_anonymous = true;
    let listener = tokio::net::TcpListener::bind(args.listen).await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let shutdown = tokio_util::sync::CancellationToken::new();
    let server = tokio::spawn(tactician::app::run(args, listener, shutdown.clone()));
    let url = format!("http://127.0.0.1:{port}/v1/users");
    let status = eventually(Duration::from_secs(10), "the anonymous server", || async {
        reqwest::get(&url).await.ok().map(|r| r.status())
    })
    .await;
    assert_eq!(status, StatusCode::OK);
    shutdown.cancel();
    server.await.unwrap().unwrap();
}

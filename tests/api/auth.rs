//! Access control: every endpoint × every role, hmi binding, revocation, bad headers,
//! secure defaults, CORS, rate limits and load shedding.

use std::io::Write;
use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

use crate::helpers::{TestApp, ctx, eventually, spawn_app, spawn_app_with, test_settings};

async fn create_token(app: &TestApp, admin: Option<&str>, body: Value) -> (String, String) {
    let mut r = app.client.post(app.url("/v1/tokens")).json(&body);
    if let Some(t) = admin {
        r = r.bearer_auth(t);
    }
    let response = r.send().await.unwrap();
    assert_eq!(response.status(), StatusCode::CREATED);
    let v: Value = response.json().await.unwrap();
    (
        v["id"].as_str().unwrap().to_string(),
        v["token"].as_str().unwrap().to_string(),
    )
}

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

#[tokio::test]
async fn cors_answers_only_the_configured_origins() {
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn beyond_the_concurrency_limit_requests_are_shed_at_once_with_503() {
    let app = spawn_app_with(|a| a.max_concurrent_requests = 1).await;
    // Hold the only slot with a request whose body never arrives. If a probe races it for
    // the slot, the stalled request is the one shed; then stall again.
    let mut stalls = Vec::new();
    let shed = eventually(Duration::from_secs(10), "a shed request", || {
        let mut stalled = std::net::TcpStream::connect(app.address).unwrap();
        write!(stalled, "POST /v1/users/u/feedback HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{{").unwrap();
        stalls.push(stalled);
        async {
            tokio::time::sleep(Duration::from_millis(20)).await;
            let r = app.client.get(app.url("/v1/users")).send().await.ok()?;
            (r.status() == StatusCode::SERVICE_UNAVAILABLE).then_some(r)
        }
    })
    .await;
    assert_eq!(shed.headers()["retry-after"], "1");
    assert_eq!(shed.headers()["content-type"], "application/problem+json");
    drop(stalls);
    let ok = eventually(
        Duration::from_secs(5),
        "service after the burst",
        || async {
            let r = app.client.get(app.url("/v1/users")).send().await.ok()?;
            (r.status() == StatusCode::OK).then_some(())
        },
    )
    .await;
    let () = ok;
}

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

//! Who may see the pages: the redirect without a session, the login form and its refusals,
//! the cookie's attributes, sign-out, and revocation ending a session.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;

use super::{Browser, Page};
use crate::helpers::{TestApp, create_token, eventually, spawn_app, spawn_app_with};

/// Every page of the dashboard, for a seeded user `s1`.
const PAGES: [&str; 5] = [
    "/ui/",
    "/ui/evaluation",
    "/ui/users",
    "/ui/users/s1",
    "/ui/no-such-page",
];

/// A server with an admin token (so authentication is on); its secret.
async fn secured_app(tweak: impl FnOnce(&mut tactician::config::ServeArgs)) -> (TestApp, String) {
    let app = spawn_app_with(tweak).await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin", "name": "ops"})).await;
    (app, admin)
}

fn assert_secured(page: &Page, path: &str) {
    let csp = page
        .headers
        .get("content-security-policy")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_else(|| panic!("{path}: no content security policy"));
    assert!(csp.starts_with("default-src 'none'"), "{path}: {csp}");
    assert_eq!(page.headers["cache-control"], "no-store", "{path}");
    assert_eq!(page.headers["x-content-type-options"], "nosniff", "{path}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_session_every_page_sends_the_browser_to_the_login_form() {
    let (app, admin) = secured_app(|_| {}).await;
    let browser = Browser::new();
    for path in PAGES.iter().copied().chain(["/ui"]) {
        let page = browser.get(&app, path).await;
        assert!(
            [StatusCode::SEE_OTHER, StatusCode::PERMANENT_REDIRECT].contains(&page.status),
            "{path}: {}",
            page.status
        );
        assert_secured(&page, path);
        let to = page.location().unwrap();
        assert!(
            to == "/ui/login" || (path == "/ui" && to == "/ui/"),
            "{path} → {to}"
        );
    }
    let form = browser.get(&app, "/ui/login").await;
    assert_eq!(form.status, StatusCode::OK);
    assert!(form.body.contains("name=\"token\"") && form.body.contains("type=\"password\""));
    assert_secured(&form, "/ui/login");
    // A bearer token is not a session: the pages ask for the form.
    let bearer = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    let answer = bearer
        .get(app.url("/ui/"))
        .bearer_auth(&admin)
        .send()
        .await
        .unwrap();
    assert_eq!(answer.status(), StatusCode::SEE_OTHER);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dashboard_token_signs_in_with_a_strict_http_only_cookie_that_never_carries_the_token() {
    let (app, admin) = secured_app(|_| {}).await;
    let (_, dashboard) = create_token(
        &app,
        Some(&admin),
        json!({"role": "dashboard", "name": "wall"}),
    )
    .await;
    let stored = app
        .client
        .post(app.url("/v1/users/s1/feedback"))
        .bearer_auth(&admin)
        .json(&json!({"reward": 1, "action": "lane_keep",
               "context": {"front_gap_m": 30, "rear_gap_m": 20, "rear_speed_kph": 80}}))
        .send()
        .await
        .unwrap();
    assert_eq!(stored.status(), StatusCode::CREATED);
    for token in [&dashboard, &admin] {
        let mut browser = Browser::new();
        let signed_in = browser.login(&app, token).await;
        assert_eq!(
            signed_in.status,
            StatusCode::SEE_OTHER,
            "{}",
            signed_in.body
        );
        assert_eq!(signed_in.location(), Some("/ui/"));
        let cookie = signed_in.set_cookie().unwrap().to_string();
        let attributes: Vec<&str> = cookie.split("; ").skip(1).collect();
        for wanted in [
            "HttpOnly",
            "SameSite=Strict",
            "Path=/ui",
            "Secure",
            "Max-Age=28800",
        ] {
            assert!(attributes.contains(&wanted), "{wanted} missing: {cookie}");
        }
        assert!(
            !cookie.contains(token.as_str()),
            "the cookie carries the token"
        );
        for path in PAGES {
            let page = browser.get(&app, path).await;
            let expected = if path.ends_with("no-such-page") {
                StatusCode::NOT_FOUND
            } else {
                StatusCode::OK
            };
            assert_eq!(page.status, expected, "{path}: {}", page.body);
            assert_secured(&page, path);
            assert!(
                !page.body.contains(token.as_str()),
                "{path} shows the token"
            );
            assert!(page.body.contains("Sign out"), "{path}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_and_hmi_tokens_and_bad_tokens_cannot_sign_in_and_the_form_says_why() {
    let (app, admin) = secured_app(|_| {}).await;
    let (_, fleet) = create_token(&app, Some(&admin), json!({"role": "fleet", "name": "f"})).await;
    let (_, hmi) = create_token(
        &app,
        Some(&admin),
        json!({"role": "hmi", "name": "h", "user_id": "car-1"}),
    )
    .await;
    for (token, role) in [(&fleet, "fleet"), (&hmi, "hmi")] {
        let mut browser = Browser::new();
        let refused = browser.login(&app, token).await;
        assert_eq!(refused.status, StatusCode::FORBIDDEN, "{role}");
        assert!(refused.set_cookie().is_none(), "{role} got a cookie");
        assert!(
            refused
                .body
                .contains(&format!("A {role} token cannot open the dashboard")),
            "{}",
            refused.body
        );
        assert!(
            !refused.body.contains(token.as_str()),
            "the form repeats the token"
        );
        assert_eq!(
            browser.get(&app, "/ui/").await.status,
            StatusCode::SEE_OTHER
        );
    }
    let mut browser = Browser::new();
    let unknown = browser.login(&app, "tct_0123456789ab_notatoken").await;
    assert_eq!(unknown.status, StatusCode::UNAUTHORIZED);
    assert!(unknown.body.contains("not valid") && unknown.set_cookie().is_none());
    assert!(!unknown.body.contains("notatoken"));
    let empty = browser.login(&app, "  ").await;
    assert_eq!(empty.status, StatusCode::UNPROCESSABLE_ENTITY);
    let wrong_type = reqwest::Client::new()
        .post(app.url("/ui/login"))
        .json(&json!({"token": admin}))
        .send()
        .await
        .unwrap();
    assert_eq!(wrong_type.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn revoking_the_token_ends_its_sessions_within_a_second_and_sign_out_removes_the_cookie() {
    let (app, admin) = secured_app(|_| {}).await;
    let (id, dashboard) = create_token(
        &app,
        Some(&admin),
        json!({"role": "dashboard", "name": "d"}),
    )
    .await;
    let mut browser = Browser::new();
    browser.login(&app, &dashboard).await;
    let mut other = Browser::new();
    other.login(&app, &admin).await;
    assert_eq!(browser.get(&app, "/ui/").await.status, StatusCode::OK);

    let revoked = app
        .client
        .delete(app.url(&format!("/v1/tokens/{id}")))
        .bearer_auth(&admin)
        .send()
        .await
        .unwrap();
    assert!(revoked.status().is_success());
    eventually(Duration::from_secs(1), "the session to end", || async {
        (browser.get(&app, "/ui/").await.status == StatusCode::SEE_OTHER).then_some(())
    })
    .await;
    assert_eq!(
        other.get(&app, "/ui/").await.status,
        StatusCode::OK,
        "another token's session goes on"
    );

    let out = other.logout(&app).await;
    assert_eq!(out.status, StatusCode::SEE_OTHER);
    assert_eq!(out.location(), Some("/ui/login"));
    let cleared = out.set_cookie().unwrap();
    assert!(cleared.starts_with("tactician_session=;") && cleared.contains("Max-Age=0"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_or_foreign_cookie_is_no_session_and_the_cookie_settings_apply() {
    let (app, admin) = secured_app(|args| {
        args.dashboard.ui_insecure_cookie = true;
        args.dashboard.ui_session_secs = 600;
    })
    .await;
    let mut browser = Browser::new();
    let signed_in = browser.login(&app, &admin).await;
    let cookie = signed_in.set_cookie().unwrap();
    assert!(
        !cookie.contains("Secure") && cookie.contains("Max-Age=600"),
        "{cookie}"
    );
    let good = browser.cookie.clone().unwrap();

    // The same cookie on another database's server is refused there.
    let (elsewhere, _) = secured_app(|_| {}).await;
    assert_eq!(
        browser.get(&elsewhere, "/ui/").await.status,
        StatusCode::SEE_OTHER
    );

    let (claims, tag) = good.rsplit_once('.').unwrap();
    let (token, expires) = claims.rsplit_once('.').unwrap();
    let later: i64 = expires.parse::<i64>().unwrap() + 86_400_000;
    for forged in [
        format!("{token}.{later}.{tag}"),
        format!("{claims}.{}", tag.replace('A', "B")),
        "tactician_session=".to_string(),
    ] {
        let forged_browser = Browser {
            cookie: Some(format!("tactician_session={forged}")),
            ..Browser::new()
        };
        assert_eq!(
            forged_browser.get(&app, "/ui/").await.status,
            StatusCode::SEE_OTHER,
            "{forged}"
        );
    }
    assert_eq!(browser.get(&app, "/ui/").await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_a_server_without_tokens_the_pages_are_open_like_the_api() {
    let app = spawn_app().await;
    let browser = Browser::new();
    let page = browser.get(&app, "/ui/").await;
    assert_eq!(page.status, StatusCode::OK);
    assert!(page.body.contains("runs without authentication"));
    let form = browser.get(&app, "/ui/login").await;
    assert!(form.body.contains("the pages are open"));
}

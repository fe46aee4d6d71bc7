//! Exploration strategies and the safety envelope through HTTP.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{TestApp, ctx, post_grid_events, spawn_app_with};

/// Rear gap (m) and rear speed (km/h) inside the envelope of 20 m and 1.5 s.
fn inside(rear: f64, speed: f64) -> bool {
    rear < 20.0 || (speed > 0.0 && rear < 1.5 * speed / 3.6)
}

/// Trains `user` to want a lane change everywhere: a personal model that would change lanes
/// inside the envelope too.
async fn train_keen_user(app: &TestApp, user: &str) {
    post_grid_events(app, user, 0, 60, 4, |_, _, _| true).await;
    let model = app.settled_model(user).await;
    assert_eq!(model["status"], "active", "{model}");
}

fn check_answer(d: &Value, rear: f64, speed: f64, changes_outside: &mut u32) {
    if inside(rear, speed) {
        assert_eq!(d["action"], "lane_keep", "{d}");
        assert_eq!(d["constrained"], true, "{d}");
        assert_eq!(d["propensity"], 1.0, "{d}");
        assert_eq!(d["explored"], false, "{d}");
        let expected = if rear < 20.0 {
            "min_rear_gap_m"
        } else {
            "min_rear_time_gap_s"
        };
        assert_eq!(d["constraint"], expected, "{d}");
    } else {
        assert_eq!(d["constrained"], false, "{d}");
        assert!(d["constraint"].is_null(), "{d}");
        *changes_outside += u32::from(d["action"] == "lane_change");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_decision_crosses_the_envelope_single_or_batch() {
    let app = spawn_app_with(|a| {
        a.decisions.min_rear_gap_m = 20.0;
        a.decisions.min_rear_time_gap_s = 1.5;
    })
    .await;
    train_keen_user(&app, "keen").await;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let users = ["keen", "new-car"];
    let mut changes_outside = 0;
    let mut inside_count = 0;
    let draw = |rng: &mut ChaCha8Rng| {
        let rear = rng.random_range(0.0..60.0);
        let speed = if rng.random_bool(0.1) {
            0.0
        } else {
            rng.random_range(0.0..140.0)
        };
        (rng.random_range(20.0..100.0), rear, speed)
    };
    for i in 0..200 {
        let (front, rear, speed) = draw(&mut rng);
        inside_count += u32::from(inside(rear, speed));
        let d = app
            .decide(users[i % 2], ctx(front, rear, speed), i % 4 < 2)
            .await;
        check_answer(&d, rear, speed, &mut changes_outside);
    }
    for round in 0..4 {
        let cases: Vec<(f64, f64, f64)> = (0..50).map(|_| draw(&mut rng)).collect();
        let queries: Vec<Value> = cases
            .iter()
            .enumerate()
            .map(|(i, (f, r, s))| {
                json!({"user_id": users[i % 2], "context": ctx(*f, *r, *s), "explore": round % 2 == 0})
            })
            .collect();
        let (status, body) = app
            .post("/v1/decisions/batch", &json!({"queries": queries}))
            .await;
        assert_eq!(status, StatusCode::OK, "{body}");
        for (d, (_, rear, speed)) in body["decisions"].as_array().unwrap().iter().zip(&cases) {
            inside_count += u32::from(inside(*rear, *speed));
            check_answer(d, *rear, *speed, &mut changes_outside);
        }
    }
    assert!(
        inside_count > 100,
        "{inside_count} of 400 cases inside the envelope"
    );
    assert!(
        changes_outside > 50,
        "only {changes_outside} lane changes outside the envelope"
    );

    // Feedback on a constrained decision is stored, with the propensity it was chosen with.
    let d = app.decide("keen", ctx(50.0, 5.0, 90.0), true).await;
    assert_eq!(d["constrained"], true, "{d}");
    let (status, stored) = app
        .feedback(
            "keen",
            json!({"decision_id": d["decision_id"], "reward": -1}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{stored}");
    assert_eq!(stored["propensity"], 1.0, "{stored}");
    assert_eq!(stored["action"], "lane_keep", "{stored}");

    // The population view tallies this process's decisions by source.
    let (_, population) = app.get("/v1/population/model").await;
    let tallies = population["decisions"].as_array().unwrap();
    let total = |field: &str| -> u64 { tallies.iter().map(|t| t[field].as_u64().unwrap()).sum() };
    assert_eq!(total("decisions"), 401, "{population}");
    assert_eq!(
        total("constrained"),
        u64::from(inside_count) + 1,
        "{population}"
    );
    assert_eq!(
        total("greedy") + total("uniform") + total("epsilon") + total("thompson"),
        401
    );
    let personal = tallies.iter().find(|t| t["source"] == "personal").unwrap();
    assert_eq!(personal["decisions"], 201, "{personal}");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn epsilon_explores_around_the_model_and_feedback_carries_its_propensity() {
    let app = spawn_app_with(|a| {
        a.decisions.exploration = "epsilon".into();
        a.decisions.epsilon = 0.4;
    })
    .await;
    // Without a model, explore: true is the coin.
    let d = app.decide("new-car", ctx(50.0, 30.0, 90.0), true).await;
    assert_eq!(
        (&d["strategy"], &d["propensity"]),
        (&json!("uniform"), &json!(0.5)),
        "{d}"
    );
    let d = app.decide("new-car", ctx(50.0, 30.0, 90.0), false).await;
    assert_eq!(
        (&d["strategy"], &d["explored"]),
        (&json!("greedy"), &json!(false)),
        "{d}"
    );

    train_keen_user(&app, "keen").await;
    let (mut other, mut explored, mut propensities) = (0, 0, 0.0);
    for _ in 0..200 {
        let d = app.decide("keen", ctx(50.0, 40.0, 90.0), true).await;
        propensities += d["propensity"].as_f64().unwrap();
        assert_eq!(d["strategy"], "epsilon", "{d}");
        assert_eq!(d["policy"]["source"], "personal", "{d}");
        if d["action"] == "lane_keep" {
            other += 1;
            assert_eq!(d["propensity"], 0.2, "{d}");
            assert_eq!(d["explored"], true, "{d}");
        } else {
            assert_eq!(d["propensity"], 0.8, "{d}");
        }
        explored += u32::from(d["explored"] == true);
    }
    // ε = 0.4: the other arm 20 % of the time, a draw 40 %.
    assert!(
        (20..=60).contains(&other),
        "{other} of 200 took the other arm"
    );
    assert!((50..=110).contains(&explored), "{explored} of 200 explored");
    // The metrics count them by strategy and draw, and sum their propensities.
    let counted = app
        .metric_with(
            "tactician_decisions_total",
            r#"source="personal",strategy="epsilon",explored="true",constrained="false""#,
        )
        .await;
    assert_eq!(counted, f64::from(explored));
    let summed = app
        .metric_with(
            "tactician_decision_propensity_total",
            r#"source="personal""#,
        )
        .await;
    assert!(
        (summed - propensities).abs() < 1e-6,
        "{summed} vs {propensities}"
    );

    let d = app.decide("keen", ctx(60.0, 40.0, 90.0), true).await;
    let (status, stored) = app
        .feedback(
            "keen",
            json!({"decision_id": d["decision_id"], "reward": 1}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{stored}");
    assert_eq!(stored["propensity"], d["propensity"], "{stored}");
    app.stop().await;
}

#[test]
fn exploration_and_envelope_settings_are_refused_at_start_when_invalid() {
    let args = |extra: &[&str]| {
        let mut all = vec!["tactician"];
        all.extend_from_slice(extra);
        tactician::config::ServeArgs::parse_from(all)
            .unwrap()
            .check()
    };
    assert!(args(&[]).is_ok());
    for (bad, says) in [
        (&["--exploration", "greedy"][..], "unknown exploration"),
        (&["--epsilon", "0"][..], "--epsilon"),
        (&["--epsilon", "1.5"][..], "--epsilon"),
        (&["--min-rear-gap-m=-3"][..], "--min-rear-gap-m"),
        (
            &["--min-rear-time-gap-s", "NaN"][..],
            "--min-rear-time-gap-s",
        ),
    ] {
        let refused = args(bad).unwrap_err();
        assert!(refused.contains(says), "{bad:?}: {refused}");
    }
}

/// Sends `body` (or nothing) to `path` with a bearer token.
async fn call(
    app: &TestApp,
    method: reqwest::Method,
    path: &str,
    token: &str,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let mut request = app.client.request(method, app.url(path)).bearer_auth(token);
    if let Some(body) = body {
        request = request.json(&body);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

/// The strategy an exploring decision for a user without a model gets from `app`.
async fn exploring_strategy(app: &TestApp, token: &str) -> Value {
    let body = json!({"context": ctx(50.0, 30.0, 90.0), "explore": true});
    let (status, d) = call(
        app,
        reqwest::Method::POST,
        "/v1/users/car-9/decisions",
        token,
        Some(body),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{d}");
    if d["strategy"] == "greedy" {
        assert_eq!(
            (&d["explored"], &d["propensity"]),
            (&json!(false), &json!(1.0)),
            "{d}"
        );
    }
    d["strategy"].clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_admin_switches_exploration_off_for_every_process_and_it_stays_off() {
    use std::time::Duration;

    use crate::helpers::{create_token, eventually, start, test_settings};
    use reqwest::Method;

    let app = spawn_app_with(|_| {}).await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin"})).await;
    let (_, fleet) = create_token(&app, Some(&admin), json!({"role": "fleet"})).await;
    let (_, dashboard) = create_token(&app, Some(&admin), json!({"role": "dashboard"})).await;
    let mut api_args = test_settings(&app.db_path);
    api_args.role = tactician::config::ProcessRole::Api;
    let other = start(api_args.clone(), app.db_path.clone()).await;

    let (status, view) = app.get_with("/v1/exploration", &dashboard).await;
    assert_eq!(status, StatusCode::OK, "{view}");
    assert_eq!(
        view,
        json!({"enabled": true, "strategy": "thompson", "epsilon": 0.1,
               "ensemble_size": 8, "min_propensity": 0.05})
    );
    for token in [&fleet, &dashboard] {
        let off = Some(json!({"enabled": false}));
        let (status, _) = call(&app, Method::PUT, "/v1/exploration", token, off).await;
        assert_eq!(status, StatusCode::FORBIDDEN);
    }
    let (status, problem) = call(
        &app,
        Method::PUT,
        "/v1/exploration",
        &admin,
        Some(json!({"enabled": "no"})),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{problem}");
    assert_eq!(problem["errors"][0]["pointer"], "/enabled", "{problem}");
    assert_eq!(
        exploring_strategy(&other, &fleet).await,
        "uniform",
        "a refused switch changed nothing"
    );

    let off = Some(json!({"enabled": false}));
    let (status, view) = call(&app, Method::PUT, "/v1/exploration", &admin, off).await;
    assert_eq!(status, StatusCode::OK, "{view}");
    assert_eq!(view["enabled"], false);
    // This process at once, the other within a second (it polls every 250 ms).
    assert_eq!(exploring_strategy(&app, &fleet).await, "greedy");
    eventually(
        Duration::from_secs(2),
        "the other process to stop exploring",
        || async { (exploring_strategy(&other, &fleet).await == "greedy").then_some(()) },
    )
    .await;

    // Stored: a restarted process starts with exploration off.
    other.stop().await;
    let other = start(api_args, app.db_path.clone()).await;
    assert_eq!(exploring_strategy(&other, &fleet).await, "greedy");
    let (_, view) = other.get_with("/v1/exploration", &admin).await;
    assert_eq!(view["enabled"], false);

    let on = Some(json!({"enabled": true}));
    let (status, _) = call(&other, Method::PUT, "/v1/exploration", &admin, on).await;
    assert_eq!(status, StatusCode::OK);
    eventually(
        Duration::from_secs(2),
        "the first process to explore again",
        || async { (exploring_strategy(&app, &fleet).await == "uniform").then_some(()) },
    )
    .await;
    other.stop().await;
    app.stop().await;
}

/// A short online loop through HTTP under the default, Thompson sampling: a user who wants a
/// lane change when the rear gap is over 35 m answers every exploring decision; the worker
/// retrains between drives of 20 decisions. The user ends up agreeing with most decisions, every
/// propensity is a members' share (mixed up to 0.05), and the gate judged the answers.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thompson_learns_a_user_online_with_exact_propensities() {
    let app = spawn_app_with(|_| {}).await;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let levels = |i: usize| tactician::domain::context::FEATURES[i].levels;
    let allowed: Vec<f64> = (1..8)
        .map(|k| f64::from(k) / 8.0)
        .chain([0.05, 0.95, 0.5])
        .collect();
    let mut agreed = Vec::new();
    for round in 0..160 {
        let pick = |rng: &mut ChaCha8Rng, i: usize| levels(i)[rng.random_range(0..levels(i).len())];
        let (front, rear, speed) = (pick(&mut rng, 0), pick(&mut rng, 1), pick(&mut rng, 2));
        let d = app.decide("online", ctx(front, rear, speed), true).await;
        let p = d["propensity"].as_f64().unwrap();
        assert!(
            allowed.iter().any(|a| (a - p).abs() < 1e-12),
            "round {round}: {d}"
        );
        let wanted = if rear > 35.0 {
            "lane_change"
        } else {
            "lane_keep"
        };
        let yes = d["action"] == wanted;
        agreed.push(yes);
        let (status, stored) = app
            .feedback(
                "online",
                json!({"decision_id": d["decision_id"], "reward": if yes { 1 } else { -1 }}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{stored}");
        assert_eq!(stored["propensity"], d["propensity"], "{stored}");
        if d["policy"]["source"] == "personal" {
            assert_eq!(d["strategy"], "thompson", "{d}");
        }
        // As a car would, between drives: the worker catches up every 20 answers.
        if round % 20 == 19 {
            app.settled_model("online").await;
        }
    }
    let model = app.settled_model("online").await;
    assert_eq!(model["status"], "active", "{model}");
    assert_eq!(model["training"]["ensemble_members"], 8, "{model}");
    let reasons = model["gate"]["reasons"].to_string();
    assert!(reasons.contains("randomized decisions"), "{reasons}");
    let late = agreed[110..].iter().filter(|a| **a).count();
    assert!(late >= 38, "agreed with {late} of the last 50 decisions");
}

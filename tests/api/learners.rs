//! Learners and model selection through the service: the default settings end to end, the
//! upgrade from a database of the paper's models, and settings refused at start.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tactician::config::ServeArgs;

use crate::helpers::{
    ctx, post_grid_events, run_sql, session, spawn_app, spawn_app_with, start, test_settings,
};

/// Change lanes when the rear gap is large enough and the front gap small enough.
fn conjunction(front: f64, rear: f64) -> bool {
    rear > 35.0 && front < 60.0
}

fn random_context(rng: &mut ChaCha8Rng) -> (f64, f64, f64) {
    (
        rng.random_range(40.0..80.0),
        rng.random_range(10.0..60.0),
        rng.random_range(80.0..100.0),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_default_settings_learn_a_conjunction_with_a_nonlinear_learner_end_to_end() {
    // The learners' defaults; decisions log by the coin, so every propensity is 0.5. One
    // retrain after the whole session, not several along it: the first published model is
    // then the one trained on all 180 decisions.
    let app = spawn_app_with(|a| {
        a.decisions.exploration = "uniform".into();
        a.retrain_debounce_ms = 3_000;
        a.retrain_max_delay_ms = 30_000;
    })
    .await;
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let mut agreements = 0;
    // Exploring decisions answered by the rule: the fleet's own logging, propensity 0.5.
    for _ in 0..180 {
        let (front, rear, speed) = random_context(&mut rng);
        let d = app.decide("car-1", ctx(front, rear, speed), true).await;
        assert_eq!(d["propensity"], 0.5);
        let agreed = (d["action"] == "lane_change") == conjunction(front, rear);
        agreements += u32::from(agreed);
        let (status, body) = app
            .feedback(
                "car-1",
                json!({"decision_id": d["decision_id"], "reward": if agreed { 1 } else { -1 }}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{body}");
    }
    let model = app.settled_model("car-1").await;
    assert_eq!(model["status"], "active", "{model}");
    let training = &model["training"];
    assert_eq!(training["selection"], "cv");
    let learner = training["learner"].as_str().unwrap();
    assert!(["additive", "grid"].contains(&learner), "{training}");
    assert!(training["curve"].is_null(), "{training}");
    let candidates = training["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 7, "{training}");
    let validation = model["accuracy"]["validation"].as_f64().unwrap();
    assert!(
        candidates
            .iter()
            .any(|c| c["learner"] == learner && c["cv_accuracy"] == validation && c["folds"] == 5),
        "the reported validation accuracy is the winner's cross-validated one: {model}"
    );
    assert!(validation >= 0.85, "{model}");
    // Off-policy: the coin, which logged every decision, is estimated by the plain agreement
    // rate; the winner, scored fold by fold on decisions it did not see, does far better.
    let uniform = &training["off_policy"]["uniform"];
    assert_eq!(uniform["events"], 180, "{training}");
    let rate = f64::from(agreements) / 180.0;
    assert!(
        (uniform["snips"].as_f64().unwrap() - rate).abs() < 1e-12,
        "{training}"
    );
    let winner = candidates
        .iter()
        .find(|c| c["learner"] == learner && c["cv_accuracy"] == validation)
        .unwrap();
    let estimate = &winner["off_policy"];
    assert!(estimate["events"].as_u64().unwrap() > 50, "{winner}");
    assert!(
        estimate["snips_low"].as_f64().unwrap() > rate + 0.1,
        "{winner} vs {rate}"
    );

    // The published model decides fresh contexts by the rule.
    let mut agree = 0;
    for _ in 0..200 {
        let (front, rear, speed) = random_context(&mut rng);
        let d = app.decide("car-1", ctx(front, rear, speed), false).await;
        assert_eq!(d["policy"]["source"], "personal");
        agree += usize::from((d["action"] == "lane_change") == conjunction(front, rear));
    }
    assert!(agree >= 170, "{agree} of 200 decisions follow the rule");

    let (_, versions) = app.get("/v1/users/car-1/model/versions").await;
    assert_eq!(versions["versions"][0]["training"], *training);

    // Sixty more logged decisions: the next candidate is estimated beside the published
    // model, which is estimated on those sixty only (it was trained on the others).
    let before = model["active_version"].as_i64().unwrap();
    for _ in 0..60 {
        let (front, rear, speed) = random_context(&mut rng);
        let d = app.decide("car-1", ctx(front, rear, speed), true).await;
        let agreed = (d["action"] == "lane_change") == conjunction(front, rear);
        let body = json!({"decision_id": d["decision_id"], "reward": if agreed { 1 } else { -1 }});
        assert_eq!(app.feedback("car-1", body).await.0, StatusCode::CREATED);
    }
    // The newest candidate, published or kept back by step 4 (either way it was compared).
    let (next, gate) = crate::helpers::eventually(
        std::time::Duration::from_secs(60),
        "the next training",
        || async {
            let (_, m) = app.model("car-1").await;
            let (_, versions) = app.get("/v1/users/car-1/model/versions").await;
            let newest = versions["versions"][0].clone();
            (m["pending_retrain"] == false
                && newest["training"]["off_policy"]["uniform"]["events"] == 240)
                .then(|| (newest, m["gate"].clone()))
        },
    )
    .await;
    let active = &next["training"]["off_policy"]["active"];
    assert_eq!(active["events"], 60, "{next}");
    // Gate step 4 compared the two.
    let reasons = gate["reasons"].as_array().unwrap();
    let step_4 = reasons.last().and_then(Value::as_str).unwrap_or_default();
    assert!(
        step_4.contains("on 240 logged decisions")
            && step_4.contains("on the 60 it was not trained on"),
        "{reasons:?}"
    );
    assert!(
        active["snips"].as_f64().unwrap() > 0.8,
        "{next} (published {before})"
    );
    app.stop().await;
}

/// The schema and rows of the release before learners: no learner column, no logged
/// propensity, no span, reports without selection keys, migration 6 not applied.
const BEFORE_LEARNERS: &str = "
    ALTER TABLE feedback DROP COLUMN logged_propensity;
    ALTER TABLE model_versions DROP COLUMN learner;
    ALTER TABLE population_versions DROP COLUMN learner;
    ALTER TABLE user_state DROP COLUMN span;
    UPDATE model_versions SET report = json_remove(report, '$.learner', '$.selection', '$.candidates', '$.span');
    UPDATE population_versions SET report = json_remove(report, '$.learner', '$.selection', '$.candidates');
    DELETE FROM _sqlx_migrations WHERE version = 6;";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_of_paper_models_keeps_serving_them_after_the_upgrade_until_each_user_retrains()
{
    let subject = session(&tactician::sim::subjects::PANEL[0], 7);
    let app = spawn_app_with(|a| {
        a.learners =
            tactician::config::LearnerList(vec![tactician::learn::learner::LearnerName::Paper]);
        a.model_selection = tactician::learn::selection::SelectionMethod::Split;
    })
    .await;
    app.post_session("old", &subject).await;
    let before = app.settled_model("old").await;
    assert_eq!(before["status"], "active", "{before}");
    let version = before["active_version"].clone();
    let mut decisions = Vec::new();
    for demo in &subject.test_set {
        let c = crate::helpers::ctx_json(&demo.context);
        let d = app.decide("old", c.clone(), false).await;
        decisions.push((c, d["action"].clone(), d["scores"].clone()));
    }
    let (db, dir) = app.stop().await;
    run_sql(&db, BEFORE_LEARNERS).await;

    let app = start(test_settings(&db), db.clone()).await;
    let upgraded = app.settled_model("old").await;
    assert_eq!(upgraded["active_version"], version);
    assert_eq!(upgraded["training"]["learner"], "paper");
    assert_eq!(upgraded["training"]["selection"], "split");
    assert_eq!(upgraded["training"]["candidates"], json!([]));
    assert_eq!(upgraded["accuracy"], before["accuracy"]);
    for (c, action, scores) in &decisions {
        let d = app.decide("old", c.clone(), false).await;
        assert_eq!(d["policy"]["model_version"], version);
        assert_eq!((&d["action"], &d["scores"]), (action, scores), "{c}");
    }

    // New feedback retrains the user under the new defaults.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for i in 0..10 {
        let (front, rear, speed) = random_context(&mut rng);
        let (status, body) = app
            .feedback(
                "old",
                json!({"event_id": format!("after-{i}"), "context": ctx(front, rear, speed),
                       "action": "lane_keep", "reward": 1}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED, "{body}");
    }
    let retrained = app.settled_model("old").await;
    let (_, versions) = app.get("/v1/users/old/model/versions?limit=1").await;
    let latest: &Value = &versions["versions"][0];
    assert!(latest["version"].as_i64() > version.as_i64(), "{versions}");
    assert_eq!(latest["training"]["selection"], "cv", "{retrained}");
    assert_eq!(
        latest["training"]["candidates"].as_array().unwrap().len(),
        7
    );
    app.stop().await;
    drop(dir);
}

#[test]
fn learner_settings_are_parsed_and_bad_ones_refused() {
    let parsed = ServeArgs::parse_from([
        "t",
        "--learners",
        "grid, paper",
        "--model-selection",
        "split",
    ])
    .unwrap();
    assert_eq!(
        parsed.learners.0,
        vec![
            tactician::learn::learner::LearnerName::Grid,
            tactician::learn::learner::LearnerName::Paper
        ]
    );
    assert_eq!(
        parsed.check().unwrap().selection.method,
        tactician::learn::selection::SelectionMethod::Split
    );
    for bad in [
        ["--learners", "spline"],
        ["--learners", "paper,paper"],
        ["--learners", ""],
        ["--model-selection", "bootstrap"],
    ] {
        let refused = ServeArgs::parse_from(["t", bad[0], bad[1]]);
        assert!(refused.is_err(), "{bad:?} was accepted");
    }
    let one_fold = ServeArgs::parse_from(["t", "--cv-folds", "1"]).unwrap();
    let error = one_fold.check().unwrap_err();
    assert!(error.contains("cv_folds"), "{error}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_personal_model_records_the_population_version_of_its_prior() {
    let app = spawn_app().await;
    for (i, subject) in tactician::sim::subjects::PANEL[..2].iter().enumerate() {
        app.post_session(&format!("p{i}"), &session(subject, 40 + i as u64))
            .await;
    }
    let population = crate::helpers::eventually(
        std::time::Duration::from_secs(60),
        "the population model",
        || async {
            let (_, p) = app.get("/v1/population/model").await;
            (p["status"] == "active" && p["contributors"].as_array().map(Vec::len) == Some(2))
                .then_some(p)
        },
    )
    .await;
    // A new user on the paper's grid, where same-context pairs come quickly.
    post_grid_events(&app, "new", 0, 60, 8, |_, rear, _| rear > 30.0).await;
    let model = app.settled_model("new").await;
    let prior = &model["training"]["prior"];
    assert_eq!(
        prior["population_version"], population["active_version"],
        "{model}"
    );
    assert_eq!(prior["candidates"].as_array().unwrap().len(), 5, "{prior}");
    app.stop().await;
}

/// Share of the 90 grid contexts on which the user's decisions follow `wants_change`.
async fn grid_agreement(
    app: &crate::helpers::TestApp,
    user: &str,
    wants_change: impl Fn(f64, f64, f64) -> bool,
) -> f64 {
    let [front, rear, speed] = [0, 1, 2].map(|f| tactician::domain::context::FEATURES[f].levels);
    let (mut hits, mut total) = (0, 0);
    for &f in front {
        for &r in rear {
            for &s in speed {
                let d = app.decide(user, ctx(f, r, s), false).await;
                hits += usize::from((d["action"] == "lane_change") == wants_change(f, r, s));
                total += 1;
            }
        }
    }
    hits as f64 / total as f64
}

/// Whether a user wants a lane change at (front gap, rear gap, rear speed).
type Rule = fn(f64, f64, f64) -> bool;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_change_of_taste_the_user_is_trained_on_the_recent_span() {
    let app = spawn_app().await;
    let old = |_: f64, rear: f64, _: f64| rear > 30.0;
    let changes: [(&str, Rule); 2] = [
        // Conservative to assertive: a lane change wherever the old rule kept the lane too.
        ("reversal", |_, rear, _| rear > 10.0),
        // One threshold moves: the rear gap needed rises from 30 to 45 m.
        ("shift", |_, rear, _| rear > 45.0),
    ];
    for (i, (user, new)) in changes.iter().enumerate() {
        post_grid_events(&app, user, 0, 180, 60 + i as u64, old).await;
        let before = app.settled_model(user).await;
        assert_eq!(before["status"], "active", "{user}: {before}");
        assert_eq!(before["training"]["span"]["reason"], "whole_history");
        post_grid_events(&app, user, 180, 120, 70 + i as u64, new).await;
        let after = app.settled_model(user).await;
        assert_eq!(after["gate"]["verdict"], "passed", "{user}: {after}");
        let span = &after["training"]["span"];
        assert_ne!(span["reason"], "whole_history", "{user}: {span}");
        assert!(span["events"].as_u64().unwrap() <= 140, "{user}: {span}");
        assert_eq!(after["gate"]["span"], *span);
        let agreement = grid_agreement(&app, user, new).await;
        assert!(agreement >= 0.85, "{user}: {agreement} on the new rule");
    }
    app.stop().await;
}

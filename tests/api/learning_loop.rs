//! The whole loop for simulated subjects: feedback → retrain → decision → accuracy.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::Value;
use tactician::sim::subjects::PANEL;

use crate::helpers::{ctx_json, eventually, session, spawn_app};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subjects_get_personal_models_that_beat_the_population_model_and_the_inconsistent_one_is_gated()
 {
    // The cautious S1 and the eager S2 disagree most, so a model pooled over them serves
    // neither well; S4 answers "yes" to anything and must be gated.
    let app = spawn_app().await;
    let names = ["s1", "s2", "s4"];
    let sessions: Vec<_> = [PANEL[0], PANEL[1], PANEL[3]]
        .iter()
        .enumerate()
        .map(|(i, s)| session(s, 100 + i as u64))
        .collect();
    for (name, s) in names.iter().zip(&sessions) {
        app.post_session(name, s).await;
    }

    for name in &names[..2] {
        let model = app.settled_model(name).await;
        assert_eq!(model["status"], "active", "{name}: {model}");
        assert_eq!(model["policy_source"], "personal");
        assert_eq!(model["feedback_events"], 180);
        assert_eq!(model["demonstrations"], 48);
        assert!(model["gate"]["passed"].as_bool().unwrap());
        assert!(model["accuracy"]["validation"].as_f64().unwrap() >= 0.7);
        let training = &model["training"];
        match training["learner"].as_str() {
            Some("paper") => assert!(training["curve"].as_array().unwrap().len() <= 100),
            Some("additive" | "grid") => assert!(training["curve"].is_null(), "{training}"),
            other => panic!("{name}: learner {other:?}"),
        }
    }
    let gated = app.settled_model("s4").await;
    assert_eq!(gated["status"], "gated", "{gated}");
    assert!(gated["consistency_ratio"].as_f64().unwrap() < 0.6);
    assert!(
        gated["training"].is_null(),
        "a gated user must not be trained: {gated}"
    );
    assert!(
        gated["gate"]["reasons"][1]
            .as_str()
            .unwrap()
            .contains("min_consistency")
    );

    // The population model, trained on the three consistent subjects.
    let population = eventually(Duration::from_secs(60), "the population model", || async {
        let (_, p) = app.get("/v1/population/model").await;
        (p["status"] == "active" && p["contributors"].as_array().map(Vec::len) == Some(2))
            .then_some(p)
    })
    .await;
    assert_eq!(population["contributors"], serde_json::json!(["s1", "s2"]));

    // The inconsistent subject is served the population model.
    let d = app
        .decide("s4", ctx_json(&sessions[2].test_set[0].context), false)
        .await;
    assert_eq!(d["policy"]["source"], "population");

    // Test-set accuracy through the decision endpoint.
    let mut personal = Vec::new();
    for (name, s) in names.iter().zip(&sessions).take(2) {
        let mut hits = 0;
        for demo in &s.test_set {
            let d = app.decide(name, ctx_json(&demo.context), false).await;
            assert_eq!(d["policy"]["source"], "personal");
            hits += usize::from(d["action"] == demo.action.as_str());
        }
        personal.push(hits as f64 / s.test_set.len() as f64);
    }
    let (status, eval) = app.get("/v1/evaluation").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(eval["users"], serde_json::json!(names));
    let diagonal: Vec<f64> = (0..2)
        .map(|i| eval["matrix"][i][i].as_f64().unwrap())
        .collect();
    for i in 0..2 {
        assert!(
            (diagonal[i] - personal[i]).abs() < 1e-9,
            "matrix and decisions disagree for s{}",
            i + 1
        );
    }
    assert!(eval["matrix"][0][2].is_null(), "s4 has no personal model");
    let population_acc: Vec<f64> = (0..2)
        .map(|i| eval["population"][i].as_f64().unwrap())
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&personal) > mean(&population_acc) + 0.05,
        "personal {personal:?} vs population {population_acc:?}"
    );
    let customized = eval["customized_mean"].as_f64().unwrap();
    let non_customized = eval["non_customized_mean"].as_f64().unwrap();
    assert!(customized > non_customized + 0.05, "{eval}");

    // The dashboard list agrees.
    let (_, users) = app.get("/v1/users").await;
    let statuses: Vec<&Value> = users["users"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| &u["status"])
        .collect();
    assert_eq!(statuses, ["active", "active", "gated"]);
}

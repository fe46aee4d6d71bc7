//! Each page shows the figures the JSON API gives for the same users: a labelled value equal
//! to the API's number, as many marks in a chart as it has bins, users or runs.

use reqwest::StatusCode;
use serde_json::{Value, json};

use super::{Browser, FLEET, cells, figure, fleet_settings, rows, seed_fleet};
use tactician::domain::action::Action;
use tactician::sim::subjects::PANEL;

use crate::helpers::{TestApp, ctx_json, session, spawn_app, spawn_app_with};

/// The API's number as the pages write it: three decimals, a dash for null.
fn ratio(v: &Value) -> String {
    v.as_f64().map_or("–".to_string(), |x| format!("{x:.3}"))
}

/// `floor(x · 20)`, the last bin holding 1: the bins of the fleet's distributions.
fn bin(x: f64) -> usize {
    ((x * 20.0).floor() as usize).min(19)
}

async fn api_users(app: &TestApp, query: &str) -> Vec<Value> {
    let (status, page) = app.get(&format!("/v1/users?limit=500{query}")).await;
    assert_eq!(status, StatusCode::OK, "{page}");
    page["users"].as_array().unwrap().clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_page_shows_the_apis_figures_for_a_seeded_fleet() {
    let app = spawn_app_with(fleet_settings).await;
    seed_fleet(&app).await;
    let decisions = 7;
    for _ in 0..decisions {
        app.decide(
            "s1",
            json!({"front_gap_m": 40, "rear_gap_m": 30, "rear_speed_kph": 90}),
            true,
        )
        .await;
    }
    let browser = Browser::new();
    let users = api_users(&app, "").await;
    assert_eq!(users.len(), FLEET.len());

    // The fleet: statuses, distributions, the population model, this process's counters.
    let fleet = browser.get(&app, "/ui/").await;
    assert_eq!(fleet.status, StatusCode::OK);
    for status in ["collecting", "gated", "active"] {
        let n = users.iter().filter(|u| u["status"] == status).count();
        assert_eq!(
            fleet.figure(&format!("status-{status}")),
            n.to_string(),
            "{status}"
        );
    }
    assert_eq!(fleet.figure("users"), users.len().to_string());
    assert_eq!(fleet.marks("chart-status"), 3);
    assert_eq!(fleet.marks("chart-consistency"), 20);
    assert_eq!(fleet.marks("chart-accuracy"), 20);
    let with_ratio = users
        .iter()
        .filter(|u| u["consistency_ratio"].is_number())
        .count();
    assert_eq!(fleet.figure("consistency-users"), with_ratio.to_string());
    // Each ratio's bin holds a bar as tall as the users in it.
    for u in &users {
        if let Some(r) = u["consistency_ratio"].as_f64() {
            let n = users
                .iter()
                .filter(|v| v["consistency_ratio"].as_f64().map(bin) == Some(bin(r)))
                .count();
            let low = bin(r) as f64 * 0.05;
            assert!(
                fleet.body.contains(&format!(
                    "<title>{low:.2}–{:.2}: {n} users</title>",
                    low + 0.05
                )),
                "bin of {r}"
            );
        }
    }
    let active = users.iter().filter(|u| u["status"] == "active").count();
    assert_eq!(fleet.figure("accuracy-users"), active.to_string());
    let (_, population) = app.get("/v1/population/model").await;
    assert_eq!(
        fleet.figure("population-contributors"),
        population["contributors"]
            .as_array()
            .unwrap()
            .len()
            .to_string()
    );
    assert_eq!(
        fleet.figure("population-validation"),
        ratio(&population["accuracy"]["validation"])
    );
    assert_eq!(fleet.figure("decisions"), decisions.to_string());
    let stored = users
        .iter()
        .map(|u| u["feedback_events"].as_u64().unwrap())
        .sum::<u64>();
    assert_eq!(fleet.figure("feedback"), stored.to_string());
    assert!(fleet.marks("chart-decisions") >= 1);
    assert!(fleet.body.contains("this process's own"));
    let steps: usize = [
        "data",
        "consistency",
        "answers",
        "training",
        "validation",
        "promotion",
        "passed",
    ]
    .iter()
    .filter_map(|s| figure(&fleet.body, &format!("step-{s}")))
    .map(|n| n.parse::<usize>().unwrap())
    .sum();
    assert_eq!(
        steps,
        users.len(),
        "every user's latest verdict counted once"
    );
    assert_eq!(fleet.marks("chart-steps"), rows(&fleet.body, "steps"));

    // TABLE III: the means and a mark per cell and per population cell.
    let (_, evaluation) = app.get("/v1/evaluation").await;
    let page = browser.get(&app, "/ui/evaluation").await;
    assert_eq!(page.status, StatusCode::OK);
    let n = evaluation["users"].as_array().unwrap().len();
    assert_eq!(n, 4, "the users with demonstrations");
    assert_eq!(
        page.figure("customized-mean"),
        ratio(&evaluation["customized_mean"])
    );
    assert_eq!(
        page.figure("non-customized-mean"),
        ratio(&evaluation["non_customized_mean"])
    );
    assert_eq!(page.marks("chart-matrix"), n * n + n);
    let (_, chosen) = app.get("/v1/evaluation?users=s2,s1").await;
    let page = browser.get(&app, "/ui/evaluation?users=s2,s1").await;
    assert_eq!(page.marks("chart-matrix"), 6);
    assert_eq!(
        page.figure("customized-mean"),
        ratio(&chosen["customized_mean"])
    );
    assert!(page.body.contains(&format!(
        "<title>s1's model on s2: {}</title>",
        ratio(&chosen["matrix"][0][1])
    )));

    // A new demonstration changes its user's row, computed again, and no other: one the
    // user's own model misses, so that its cell cannot stay as it was.
    let mut demos = session(&PANEL[1], 301).test_set;
    let mut extra = demos[0];
    let served = app.decide("s2", ctx_json(&extra.context), false).await;
    extra.action = if served["action"] == "lane_change" {
        Action::LaneKeep
    } else {
        Action::LaneChange
    };
    let (status, _) = app
        .demonstration(
            "s2",
            json!({"event_id": "extra", "action": extra.action.as_str(),
                   "context": ctx_json(&extra.context)}),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED);
    demos.push(extra);
    let (_, after) = app.get("/v1/evaluation?users=s2,s1").await;
    for (j, model) in ["s2", "s1"].iter().enumerate() {
        let mut hits = 0;
        for demo in &demos {
            let d = app.decide(model, ctx_json(&demo.context), false).await;
            hits += usize::from(d["action"] == demo.action.as_str());
        }
        assert_eq!(
            after["matrix"][0][j].as_f64(),
            Some(hits as f64 / demos.len() as f64),
            "{model}'s model on s2's {} demonstrations",
            demos.len()
        );
    }
    assert_eq!(after["matrix"][1], chosen["matrix"][1]);
    assert_ne!(after["matrix"][0], chosen["matrix"][0]);

    // The users list, as the API lists them.
    let page = browser.get(&app, "/ui/users?prefix=s").await;
    let listed = api_users(&app, "&prefix=s").await;
    assert_eq!(rows(&page.body, "users"), listed.len());
    assert_eq!(listed.len(), 4);
    for u in &listed {
        assert!(page.body.contains(&format!(
            "href=\"/ui/users/{}\"",
            u["user_id"].as_str().unwrap()
        )));
    }

    // One user: the model's figures, a mark per run's ratio and accuracy, the versions.
    for name in FLEET {
        let (_, model) = app.model(name).await;
        let page = browser.get(&app, &format!("/ui/users/{name}")).await;
        assert_eq!(page.status, StatusCode::OK, "{name}");
        assert_eq!(
            page.figure("status"),
            model["status"].as_str().unwrap(),
            "{name}"
        );
        assert_eq!(
            page.figure("consistency-ratio"),
            ratio(&model["consistency_ratio"])
        );
        assert_eq!(
            page.figure("accuracy-validation"),
            ratio(&model["accuracy"]["validation"])
        );
        assert_eq!(
            page.figure("accuracy-test"),
            ratio(&model["accuracy"]["test"])
        );
        assert_eq!(
            page.figure("feedback-events"),
            model["feedback_events"].to_string()
        );
        assert_eq!(
            page.figure("verdict"),
            model["gate"]["verdict"].as_str().unwrap()
        );
        // Columns: run, when, verdict, step, events, consistency, train, validation, …
        let runs = cells(&page.body, "history");
        assert!(!runs.is_empty(), "{name}");
        let known = |column: usize| runs.iter().filter(|r| r[column] != "–").count();
        assert_eq!(page.marks("chart-history"), known(5) + known(7), "{name}");
        assert_eq!(
            runs[0][2].split(' ').next(),
            model["gate"]["verdict"].as_str(),
            "{name}: latest first"
        );
        let (_, versions) = app
            .get(&format!("/v1/users/{name}/model/versions?limit=50"))
            .await;
        let count = versions["versions"].as_array().unwrap().len();
        if count > 0 {
            assert_eq!(rows(&page.body, "versions"), count, "{name}");
        }
        assert_eq!(
            rows(&page.body, "feedback"),
            model["feedback_events"].as_u64().unwrap().min(50) as usize
        );
        if model["training"]["curve"].is_array() {
            let points = model["training"]["curve"].as_array().unwrap().len();
            assert_eq!(page.marks("chart-curve"), 2 * points, "{name}");
        }
    }

    // An erased user's row and column empty, the other user's cell kept.
    assert_eq!(app.delete("/v1/users/s1").await, StatusCode::NO_CONTENT);
    let (_, erased) = app.get("/v1/evaluation?users=s2,s1").await;
    assert_eq!(
        erased["matrix"],
        json!([[after["matrix"][0][0], null], [null, null]])
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_users_list_pages_by_the_apis_cursor_within_a_prefix() {
    let app = spawn_app().await;
    for i in 0..55 {
        for user in [format!("car-{i:02}"), format!("bus-{i:02}")] {
            let (status, _) = app
                .feedback(
                    &user,
                    json!({"reward": 1, "action": "lane_keep",
                           "context": {"front_gap_m": 30, "rear_gap_m": 20, "rear_speed_kph": 80}}),
                )
                .await;
            assert_eq!(status, StatusCode::CREATED);
        }
    }
    let browser = Browser::new();
    let first = browser.get(&app, "/ui/users?prefix=car-").await;
    assert_eq!(rows(&first.body, "users"), 50);
    let (_, api) = app.get("/v1/users?prefix=car-&limit=50").await;
    let cursor = api["next_cursor"].as_str().unwrap();
    assert_eq!(cursor, "car-49");
    let next = format!("/ui/users?prefix=car-&amp;cursor={cursor}");
    assert!(first.body.contains(&next), "a link to the next page");
    let second = browser
        .get(&app, &format!("/ui/users?prefix=car-&cursor={cursor}"))
        .await;
    assert_eq!(rows(&second.body, "users"), 5);
    assert!(second.body.contains("car-54") && !second.body.contains("bus-"));
    assert!(!second.body.contains("rel=\"next\""));

    let (status, problem) = app.get("/v1/users?prefix=car%21").await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(problem["errors"][0]["pointer"], "/prefix");
    let bad = browser.get(&app, "/ui/users?prefix=car%21").await;
    assert_eq!(bad.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(bad.body.contains("prefix may only contain"), "{}", bad.body);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_user_is_a_404_page_and_bad_input_a_422_page() {
    let app = spawn_app().await;
    let browser = Browser::new();
    let unknown = browser.get(&app, "/ui/users/nobody").await;
    assert_eq!(unknown.status, StatusCode::NOT_FOUND);
    assert!(unknown.body.contains("No data is stored for user nobody"));
    assert!(
        unknown.headers["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    let bad = browser.get(&app, "/ui/users/a%20b").await;
    assert_eq!(bad.status, StatusCode::UNPROCESSABLE_ENTITY);
    let twice = browser.get(&app, "/ui/evaluation?users=a,a").await;
    assert_eq!(twice.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(twice.body.contains("listed twice"));
    let empty = browser.get(&app, "/ui/evaluation").await;
    assert_eq!(empty.status, StatusCode::OK);
    assert!(empty.body.contains("No users with demonstrations yet"));
    let fleet = browser.get(&app, "/ui/").await;
    assert_eq!(fleet.figure("users"), "0");
}

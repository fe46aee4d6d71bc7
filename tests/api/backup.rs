//! `tactician backup` takes a consistent copy while the service runs.

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, spawn_app, start, test_settings};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_backup_taken_while_serving_restores_every_acknowledged_event() {
    let app = spawn_app().await;
    for i in 0..40 {
        let body = json!({"event_id": format!("b{i}"), "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
        assert_eq!(
            app.feedback(&format!("user-{}", i % 4), body).await.0,
            StatusCode::CREATED
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("copy.db");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args([
            "backup",
            copy.to_str().unwrap(),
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
    let again = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args([
            "backup",
            copy.to_str().unwrap(),
            "--database-url",
            &format!("sqlite://{}", app.db_path.display()),
        ])
        .output()
        .unwrap();
    assert!(!again.status.success(), "a backup never overwrites a file");

    let restored = start(test_settings(&copy), copy.clone()).await;
    for u in 0..4 {
        let (status, model) = restored.model(&format!("user-{u}")).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(model["feedback_events"], 10);
    }
    let (integrity, stored) = crate::process::inspect(&copy).await;
    assert_eq!((integrity.as_str(), stored.len()), ("ok", 40));
}

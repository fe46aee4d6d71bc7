//! Writes that fail at the operating system: the live process's file-size limit is set to one
//! byte with `prlimit` (the soft limit only: raising it back needs no privilege), so every
//! database write fails with EFBIG. Writes answer 503 with
//! Retry-After, reads and decisions keep working, nothing is corrupted, and the service
//! recovers by itself once the limit is lifted.

use std::process::Command;
use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, eventually};
use crate::process::{ServerProcess, inspect};

/// The process's soft file-size limit, as prlimit prints it.
fn soft_fsize(pid: u32) -> String {
    let out = Command::new("prlimit")
        .args([
            "--pid",
            &pid.to_string(),
            "--fsize",
            "--raw",
            "--noheadings",
            "--output=SOFT",
        ])
        .output()
        .expect("prlimit (util-linux) is needed for this test");
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

fn prlimit(pid: u32, fsize: &str) {
    let out = Command::new("prlimit")
        .args(["--pid", &pid.to_string(), &format!("--fsize={fsize}")])
        .output()
        .expect("prlimit (util-linux) is needed for this test");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failing_disk_writes_answer_503_and_the_service_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("faults.db");
    let server = ServerProcess::start(&db, &[]);
    let client = reqwest::Client::new();
    let post = |event: String| {
        let client = client.clone();
        let url = server.url("/v1/users/disk/feedback");
        async move {
            let body = json!({"event_id": event, "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
            client.post(url).json(&body).send().await.unwrap()
        }
    };
    for i in 0..5 {
        assert_eq!(
            post(format!("before-{i}")).await.status(),
            StatusCode::CREATED
        );
    }

    let original = soft_fsize(server.pid());
    prlimit(server.pid(), "1:");
    let refused = post("during".into()).await;
    assert_eq!(refused.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(refused.headers()["retry-after"], "1");
    assert_eq!(
        refused.headers()["content-type"],
        "application/problem+json"
    );
    let (status, _) = (
        client
            .get(server.url("/v1/users/disk/model"))
            .send()
            .await
            .unwrap()
            .status(),
        (),
    );
    assert_eq!(status, StatusCode::OK, "reads keep working");
    let decision = client
        .post(server.url("/v1/users/disk/decisions"))
        .json(&json!({"context": ctx(50.0, 30.0, 90.0)}))
        .send()
        .await
        .unwrap();
    assert_eq!(decision.status(), StatusCode::OK, "decisions keep working");

    prlimit(server.pid(), &format!("{original}:"));
    eventually(Duration::from_secs(10), "writes to recover", || async {
        (post("after".into()).await.status() == StatusCode::CREATED).then_some(())
    })
    .await;
    let model: serde_json::Value = client
        .get(server.url("/v1/users/disk/model"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        model["feedback_events"], 6,
        "five before, one after, none during"
    );
    drop(server);
    let (integrity, stored) = inspect(&db).await;
    assert_eq!(integrity, "ok");
    assert!(!stored.iter().any(|(_, e, _)| e == "during"));
}

//! Many clients writing at once: every 201 is readable, no duplicates, no 5xx.

use std::collections::HashMap;

use reqwest::StatusCode;
use serde_json::json;

use crate::helpers::{ctx, spawn_app};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_writers_lose_nothing_and_duplicate_nothing() {
    let app = std::sync::Arc::new(spawn_app().await);
    let mut tasks = Vec::new();
    for client in 0..16 {
        let app = std::sync::Arc::clone(&app);
        tasks.push(tokio::spawn(async move {
            let mut statuses = Vec::new();
            for i in 0..25 {
                let user = format!("user-{}", (client + i) % 8);
                // Clients 0–7 and 8–15 post the same event ids: each must be stored once.
                let event = format!("ev-{}-{i}", client % 8);
                let body = json!({"event_id": event, "reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
                let (status, _) = app.feedback(&user, body).await;
                statuses.push((user, event, status));
            }
            statuses
        }));
    }
    let mut created: HashMap<String, usize> = HashMap::new();
    let mut seen = HashMap::new();
    for t in tasks {
        for (user, event, status) in t.await.unwrap() {
            assert!(
                status == StatusCode::CREATED || status == StatusCode::OK,
                "{status}"
            );
            if status == StatusCode::CREATED {
                *created.entry(user.clone()).or_default() += 1;
                assert!(
                    seen.insert((user, event), ()).is_none(),
                    "an event was created twice"
                );
            }
        }
    }
    let total: usize = created.values().sum();
    assert_eq!(total, 200, "8 distinct client streams × 25 events");
    for (user, n) in created {
        let (_, model) = app.model(&user).await;
        assert_eq!(model["feedback_events"], n as i64, "{user}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_feedback_shares_commits() {
    let app = std::sync::Arc::new(spawn_app().await);
    let batches = app.metric("tactician_write_batch_size_count").await;
    let writes = app.metric("tactician_write_batch_size_sum").await;
    let tasks: Vec<_> = (0..48)
        .map(|i| {
            let app = std::sync::Arc::clone(&app);
            tokio::spawn(async move {
                let body =
                    json!({"reward": 1, "context": ctx(50.0, 30.0, 90.0), "action": "lane_keep"});
                app.feedback(&format!("sharer-{i}"), body).await.0
            })
        })
        .collect();
    for t in tasks {
        assert_eq!(t.await.unwrap(), StatusCode::CREATED);
    }
    let batches = app.metric("tactician_write_batch_size_count").await - batches;
    let writes = app.metric("tactician_write_batch_size_sum").await - writes;
    assert!(
        writes >= 48.0,
        "every append went through the writer: {writes}"
    );
    // One commit per write would make the two equal.
    assert!(
        batches * 2.0 <= writes,
        "{writes} writes in {batches} commits: concurrent writes should share commits"
    );
}

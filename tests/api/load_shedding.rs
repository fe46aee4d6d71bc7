//! Load shedding: beyond the concurrency limit, requests are shed at once with 503 and
//! `Retry-After`, and service resumes after the burst.

use std::io::Write;
use std::time::Duration;

use reqwest::StatusCode;

use crate::helpers::{eventually, spawn_app_with};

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

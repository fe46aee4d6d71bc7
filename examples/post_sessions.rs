//! Posts the paper's protocol (180 feedback trials) for N simulated users over HTTP, 32
//! requests in flight; used by `benches/load/perf.sh retrain`.
//!
//! `cargo run --release --example post_sessions -- http://127.0.0.1:8080 TOKEN 1000`

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use tactician::sim::subjects::{PANEL, run_protocol};
use tokio::sync::Semaphore;

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let base = args.next().ok_or("usage: post_sessions URL TOKEN USERS")?;
    let token = args.next().ok_or("usage: post_sessions URL TOKEN USERS")?;
    let users: u64 = args.next().map_or(Ok(1000), |s| s.parse())?;
    let client = reqwest::Client::new();
    let slots = Arc::new(Semaphore::new(32));
    let mut tasks = tokio::task::JoinSet::new();
    for u in 0..users {
        let session = run_protocol(&PANEL[(u % 3) as usize], &mut ChaCha8Rng::seed_from_u64(u));
        for (id, f) in session.feedback {
            let [front, rear, speed] = f.context.values();
            let body = json!({"event_id": id, "reward": f.reward.as_i64(), "action": f.action.as_str(),
                              "context": {"front_gap_m": front, "rear_gap_m": rear, "rear_speed_kph": speed}});
            let (client, url, token) = (
                client.clone(),
                format!("{base}/v1/users/retrain-{u}/feedback"),
                token.clone(),
            );
            let permit = Arc::clone(&slots).acquire_owned().await?;
            tasks.spawn(async move {
                let status = client
                    .post(url)
                    .bearer_auth(token)
                    .json(&body)
                    .send()
                    .await
                    .map(|r| r.status());
                drop(permit);
                status
            });
            while let Some(done) = tasks.try_join_next() {
                let status = done??;
                if !status.is_success() {
                    return Err(format!("feedback answered {status}").into());
                }
            }
        }
    }
    while let Some(done) = tasks.join_next().await {
        let status = done??;
        if !status.is_success() {
            return Err(format!("feedback answered {status}").into());
        }
    }
    eprintln!("posted {} feedback events", users * 180);
    Ok(())
}

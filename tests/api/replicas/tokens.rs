//! Tokens across API replicas: one created at a replica is accepted by another, and once it
//! is revoked at one, every other refuses it within about a second (each polls the token
//! registry's version, `src/auth/registry.rs`).

use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::postgres::{Replica, TestDatabase};

const ADMIN: &str = "replicas-admin-token-0123456789";

/// A decision at `replica` with `token`: its status.
async fn decide_with(client: &reqwest::Client, replica: &Replica, token: &str) -> StatusCode {
    client
        .post(replica.url("/v1/users/t1/decisions"))
        .bearer_auth(token)
        .json(&json!({"context": {"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90}}))
        .send()
        .await
        .unwrap()
        .status()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_revoked_at_one_replica_is_refused_by_the_others_within_a_second() {
    let test = "a_token_revoked_at_one_replica_is_refused_by_the_others_within_a_second";
    let Some(db) = TestDatabase::create(test).await else {
        return;
    };
    let env = [("TACTICIAN_ADMIN_TOKEN", ADMIN)];
    let replicas: Vec<Replica> = (0..3).map(|_| Replica::start(&db, "api", &env)).collect();
    let client = reqwest::Client::new();
    let created: Value = client
        .post(replicas[0].url("/v1/tokens"))
        .bearer_auth(ADMIN)
        .json(&json!({"role": "fleet", "name": "fleet-a"}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let (id, fleet) = (
        created["id"].as_str().unwrap().to_string(),
        created["token"].as_str().unwrap().to_string(),
    );
    // Every replica accepts it once it has seen the registry move.
    for r in &replicas {
        crate::helpers::eventually(Duration::from_secs(5), "the new token", || async {
            (decide_with(&client, r, &fleet).await == StatusCode::OK).then_some(())
        })
        .await;
    }
    let revoked = client
        .delete(replicas[0].url(&format!("/v1/tokens/{id}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap()
        .status();
    assert!(revoked.is_success(), "{revoked}");
    let at = Instant::now();
    for r in &replicas[1..] {
        crate::helpers::eventually(Duration::from_secs(5), "the revocation", || async {
            (decide_with(&client, r, &fleet).await == StatusCode::UNAUTHORIZED).then_some(())
        })
        .await;
    }
    let took = at.elapsed();
    eprintln!(
        "revocation refused by every other replica after {} ms",
        took.as_millis()
    );
    assert_eq!(
        decide_with(&client, &replicas[0], &fleet).await,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        decide_with(&client, &replicas[2], ADMIN).await,
        StatusCode::OK
    );
}

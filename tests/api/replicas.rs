//! Several processes on one PostgreSQL database, each the real binary: API replicas serve
//! what any worker publishes, decision ids and duplicates hold across them, workers share
//! users by leases (one training per retrain, a dead worker's user taken over once its lease
//! runs out), and no acknowledged event is lost or doubled when a replica dies. Each test
//! makes a database of its own (`crate::postgres`), so they run when
//! `TACTICIAN_TEST_POSTGRES_URL` names a server and say they were skipped otherwise.

use std::collections::{BTreeMap, HashSet};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use reqwest::StatusCode;
use serde_json::{Value, json};
use tactician::sim::subjects::PANEL;

use crate::helpers::{ctx, ctx_json, eventually, session};
use crate::postgres::{Replica, TestDatabase};

mod load;
mod tokens;

const RETRAINS: &str = "tactician_retrains_total";

fn unix_ms() -> i64 {
    i64::try_from(
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_millis(),
    )
    .unwrap()
}

/// A simulated subject's 180 feedback trials, each with its event id.
fn trials(seed: u64) -> Vec<Value> {
    let s = session(&PANEL[0], seed);
    s.feedback
        .iter()
        .map(|(id, f)| {
            json!({"event_id": id, "context": ctx_json(&f.context),
                   "action": f.action.as_str(), "reward": f.reward.as_i64()})
        })
        .collect()
}

/// Posts `trials` to `replica`, each stored anew.
async fn post_all(replica: &Replica, user: &str, trials: &[Value]) {
    for body in trials {
        let (status, stored) = replica.feedback(user, body).await;
        assert_eq!(status, StatusCode::CREATED, "{stored}");
    }
}

/// Waits until `user`'s stored feedback (`events` of it) has all been through the gate.
async fn settled(replica: &Replica, user: &str, events: usize, deadline: Duration) -> Value {
    eventually(deadline, &format!("{user}'s retrain"), || async {
        let model = replica.model(user).await;
        (model["pending_retrain"] == false
            && model["feedback_events"] == events
            && !model["gate"]["verdict"].is_null())
        .then_some(model)
    })
    .await
}

/// Gate runs a worker counted (the population model's apart).
async fn gate_runs(worker: &Replica) -> f64 {
    worker.metric(RETRAINS, "").await - worker.metric(RETRAINS, r#"outcome="population""#).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_api_replicas_and_two_workers_share_one_database() {
    let test = "three_api_replicas_and_two_workers_share_one_database";
    let Some(db) = TestDatabase::create(test).await else {
        return;
    };
    let user = "s1";
    let lease = [("TACTICIAN_LEASE_SECS", "3")];
    let api: Vec<Replica> = (0..3).map(|_| Replica::start(&db, "api", &lease)).collect();
    let workers: Vec<Replica> = (0..2)
        .map(|_| Replica::start(&db, "worker", &lease))
        .collect();
    // The session in six parts, each trained before the next is posted: six retrains at
    // least, each one the two workers both schedule and one claims.
    let trials = trials(11);
    let posted = trials.len();
    for (i, part) in trials.chunks(30).enumerate() {
        post_all(&api[0], user, part).await;
        if (i + 1) * 30 < posted {
            settled(&api[1 + i % 2], user, (i + 1) * 30, Duration::from_secs(60)).await;
        }
    }

    // Which version each replica serves, and when it first served it: watched until the
    // session is trained and every replica serves the published version.
    let mut first_seen: Vec<BTreeMap<i64, (Instant, i64)>> = vec![BTreeMap::new(); 3];
    let mut published: Option<(i64, Instant)> = None;
    let started = Instant::now();
    loop {
        for (r, replica) in api.iter().enumerate() {
            if let Some(v) = replica.served_version(user).await {
                first_seen[r]
                    .entry(v)
                    .or_insert((Instant::now(), unix_ms()));
            }
        }
        if published.is_none() {
            let model = api[0].model(user).await;
            if model["pending_retrain"] == false && model["status"] == "active" {
                let version = model["active_version"].as_i64().unwrap();
                published = Some((version, Instant::now()));
                eprintln!(
                    "{test}: version {version}, trained on all {posted} events, published {:?} after the last was stored",
                    started.elapsed()
                );
            }
        }
        if let Some((version, at)) = published {
            if first_seen.iter().all(|seen| seen.contains_key(&version)) {
                break;
            }
            assert!(
                at.elapsed() < Duration::from_secs(20),
                "version {version} is not served by every replica 20 s after it was published: {first_seen:?}"
            );
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no model was published"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let (version, _) = published.unwrap();
    let seen: Vec<(Instant, i64)> = first_seen.iter().map(|s| s[&version]).collect();
    let last = seen.iter().map(|s| s.0).max().unwrap();
    let committed = db.published_at_ms(user, version).await.unwrap();
    eprintln!(
        "{test}: served by all three replicas {:?} after replica 1 first served it; from the worker logging it (just before its commit) to each replica serving it: {:?} ms",
        last.saturating_duration_since(seen[0].0),
        seen.iter().map(|s| s.1 - committed).collect::<Vec<_>>(),
    );

    // A decision id issued by one replica is redeemed at another, once.
    let d = api[1].decide(user, ctx(60.0, 40.0, 90.0)).await;
    assert_eq!(d["policy"]["model_version"], version);
    let id = d["decision_id"].as_str().unwrap();
    let redeem = json!({"decision_id": id, "reward": 1});
    let (status, stored) = api[2].feedback(user, &redeem).await;
    assert_eq!(status, StatusCode::CREATED, "{stored}");
    assert_eq!(stored["model_version"], version);
    let (status, again) = api[0].feedback(user, &redeem).await;
    assert_eq!((status, &again), (StatusCode::OK, &stored));
    let other = json!({"decision_id": id, "reward": -1});
    assert_eq!(api[0].feedback(user, &other).await.0, StatusCode::CONFLICT);
    let other = json!({"decision_id": id, "reward": 1, "event_id": "another"});
    assert_eq!(api[1].feedback(user, &other).await.0, StatusCode::CONFLICT);

    // Exactly one worker ran each gate run: every claim of the user's lease (its
    // generation) is a gate run one of the two workers counted, the versions are 1..n, and
    // no two of them were trained on the same events.
    let model = settled(&api[1], user, posted + 1, Duration::from_secs(60)).await;
    let claims = db.lease(user).await.unwrap().generation;
    let runs = eventually(Duration::from_secs(10), "the workers' counts", || async {
        let runs = [gate_runs(&workers[0]).await, gate_runs(&workers[1]).await];
        (runs[0] + runs[1] == claims as f64).then_some(runs)
    })
    .await;
    for w in &workers {
        assert_eq!(w.metric("tactician_worker_active", "").await, 1.0);
    }
    let versions = api[2].versions(user).await;
    let mut numbers: Vec<i64> = versions
        .iter()
        .map(|v| v["version"].as_i64().unwrap())
        .collect();
    numbers.sort_unstable();
    assert_eq!(numbers, (1..=versions.len() as i64).collect::<Vec<_>>());
    let spans: HashSet<(String, i64)> = versions
        .iter()
        .map(|v| {
            let span = &v["training"]["span"];
            let first = span["first_event_id"].as_str().unwrap().to_string();
            (first, span["events"].as_i64().unwrap())
        })
        .collect();
    assert_eq!(
        spans.len(),
        versions.len(),
        "a span trained twice: {versions:?}"
    );
    // Every span is the whole history (it is shorter than the history window), so each
    // version was trained on more events than the one before.
    let mut by_version: Vec<(i64, i64)> = versions
        .iter()
        .map(|v| {
            (
                v["version"].as_i64().unwrap(),
                v["feedback_events"].as_i64().unwrap(),
            )
        })
        .collect();
    by_version.sort_unstable();
    assert!(
        by_version.windows(2).all(|w| w[0].1 < w[1].1),
        "two versions on the same events: {by_version:?}"
    );
    let passed = versions.iter().filter(|v| v["verdict"] == "passed").count();
    let counted = workers[0].metric(RETRAINS, r#"outcome="passed""#).await
        + workers[1].metric(RETRAINS, r#"outcome="passed""#).await;
    assert_eq!(counted, passed as f64, "{versions:?}");
    assert!(versions.len() as i64 <= claims);
    assert_eq!(
        model["active_version"],
        versions
            .iter()
            .filter(|v| v["published"] == true)
            .map(|v| v["version"].as_i64().unwrap())
            .max()
            .unwrap()
    );
    eprintln!(
        "{test}: {claims} gate runs ({} and {} by the two workers), {} versions ({passed} passed), spans all distinct",
        runs[0],
        runs[1],
        versions.len()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_while_training_is_taken_over_after_its_lease() {
    let test = "a_worker_killed_while_training_is_taken_over_after_its_lease";
    let Some(db) = TestDatabase::create(test).await else {
        return;
    };
    let user = "slow";
    let api = Replica::start(&db, "api", &[]);
    let trials = trials(12);
    let posted = trials.len();
    post_all(&api, user, &trials).await;
    // The paper's trainer with its stop rule off runs its one fit to the step cap: seconds.
    let slow = [
        ("TACTICIAN_LEASE_SECS", "2"),
        ("TACTICIAN_LEARNERS", "paper"),
        ("TACTICIAN_STOP_SD", "0"),
        ("TACTICIAN_STEP_CAP", "20000"),
    ];
    let mut workers: Vec<Replica> = (0..2)
        .map(|_| Replica::start(&db, "worker", &slow))
        .collect();
    let holder = eventually(Duration::from_secs(30), "a training", || async {
        for (i, w) in workers.iter().enumerate() {
            if w.metric("tactician_trainings_running", "").await >= 1.0 {
                return Some(i);
            }
        }
        None
    })
    .await;
    let claimed = db.lease(user).await.unwrap();
    assert_eq!(claimed.generation, 1, "{claimed:?}");
    assert!(claimed.expires_ms > claimed.now_ms, "{claimed:?}");
    workers.remove(holder).kill();
    let killed_at = Instant::now();
    let survivor = workers.pop().unwrap();
    // The dead worker's last renewal is final now.
    let dead = db.lease(user).await.unwrap();
    let (trained, newest) = db.trained_through(user).await;
    assert!(
        trained < newest,
        "the training ended before the kill: make it slower"
    );

    // The survivor claims the user once the dead worker's lease has run out, not before.
    let taken = eventually(Duration::from_secs(30), "the takeover", || async {
        let lease = db.lease(user).await.unwrap();
        (lease.generation > dead.generation).then_some(lease)
    })
    .await;
    let claim_after = killed_at.elapsed();
    assert_ne!(taken.owner, dead.owner);
    assert_eq!(taken.generation, 2);
    assert!(
        taken.now_ms >= dead.expires_ms,
        "claimed {} ms before the dead worker's lease ran out",
        dead.expires_ms - taken.now_ms
    );
    let model = settled(&api, user, posted, Duration::from_secs(90)).await;
    let published_after = killed_at.elapsed();
    assert_eq!(model["feedback_events"], posted);
    let versions = api.versions(user).await;
    assert_eq!(versions.len(), 1, "{versions:?}");
    assert_eq!(versions[0]["version"], 1);
    assert_eq!(versions[0]["feedback_events"], posted);
    assert_eq!(db.trained_through(user).await.0, newest);
    assert_eq!(db.lease(user).await.unwrap().generation, 2);
    // The survivor ran the one gate run (its count and log follow the record).
    let retrained = eventually(Duration::from_secs(10), "the survivor's count", || async {
        let logged = survivor.process.logged("retrained");
        (gate_runs(&survivor).await == 1.0 && logged.len() == 1).then_some(logged)
    })
    .await;
    let trained_ms = &retrained[0]["train.duration_ms"];
    eprintln!(
        "{test}: killed {}'s training; lease expired {} ms after the kill, claimed by the survivor {claim_after:?} after it, retrained ({trained_ms} ms) and {} {published_after:?} after it; 1 version of {posted} events",
        dead.owner,
        dead.expires_ms - dead.now_ms,
        model["status"],
    );
}

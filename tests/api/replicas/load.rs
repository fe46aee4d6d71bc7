//! Replicas under feedback load: one killed mid-stream loses no acknowledged event and
//! doubles none, and appends from three at once are all read by the worker and trained.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reqwest::StatusCode;
use serde_json::{Value, json};

use super::settled;
use crate::helpers::ctx;
use crate::postgres::{Replica, TestDatabase};

/// Event `i` of a client: the same body every time it is sent.
fn event(id: &str, i: usize) -> Value {
    let front = [20.0, 40.0, 60.0, 80.0][i % 4];
    let change = (i / 4).is_multiple_of(2);
    // One answer per context: the user prefers changing lanes with a front gap below 50 m.
    let agreed = change == (front < 50.0);
    json!({"event_id": id, "context": ctx(front, 30.0, 90.0),
           "action": if change { "lane_change" } else { "lane_keep" },
           "reward": if agreed { 1 } else { -1 }})
}

/// What one client saw before its replica died.
#[derive(Default)]
struct Sent {
    acknowledged: Vec<(String, String)>,
    /// Sent without an answer: stored or not.
    in_doubt: Option<(String, String)>,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_api_replica_killed_under_feedback_load_loses_no_acknowledged_event() {
    let test = "an_api_replica_killed_under_feedback_load_loses_no_acknowledged_event";
    let Some(db) = TestDatabase::create(test).await else {
        return;
    };
    const CLIENTS: usize = 6;
    let a = Arc::new(Replica::start(&db, "api", &[]));
    let b = Replica::start(&db, "api", &[]);
    let mut clients = Vec::new();
    for k in 0..CLIENTS {
        let a = Arc::clone(&a);
        clients.push(tokio::spawn(async move {
            let (user, mut sent) = (format!("load-{k}"), Sent::default());
            for i in 0.. {
                let id = format!("k{k}-{i}");
                match a
                    .try_post(&format!("/v1/users/{user}/feedback"), &event(&id, i))
                    .await
                {
                    Some((StatusCode::CREATED | StatusCode::OK, _)) => {
                        sent.acknowledged.push((user.clone(), id));
                    }
                    Some((status, body)) => panic!("{id}: {status} {body}"),
                    None => {
                        sent.in_doubt = Some((user, id));
                        return sent;
                    }
                }
            }
            unreachable!()
        }));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    tokio::time::sleep(Duration::from_millis(rng.random_range(500..1500))).await;
    a.sigkill();
    let mut sent = Vec::new();
    for c in clients {
        sent.push(c.await.unwrap());
    }
    drop(a);

    let stored = db.stored_events().await;
    assert!(
        stored.iter().all(|(_, _, n)| *n == 1),
        "an event is stored twice"
    );
    let stored: HashSet<(String, String)> = stored.into_iter().map(|(u, e, _)| (u, e)).collect();
    let acknowledged: HashSet<(String, String)> = sent
        .iter()
        .flat_map(|s| s.acknowledged.iter().cloned())
        .collect();
    let lost = acknowledged.difference(&stored).count();
    assert_eq!(lost, 0, "acknowledged events lost");

    // Each client retries at the other replica what had no answer, and one acknowledged event.
    let (mut created, mut duplicates) = (0, 0);
    for s in &sent {
        let retries = s.in_doubt.iter().chain(s.acknowledged.last());
        for (user, id) in retries {
            let i: usize = id.rsplit('-').next().unwrap().parse().unwrap();
            let (status, body) = b.feedback(user, &event(id, i)).await;
            match status {
                StatusCode::CREATED => created += 1,
                StatusCode::OK => duplicates += 1,
                _ => panic!("{id} retried: {status} {body}"),
            }
            let acked = s.acknowledged.last() == Some(&(user.clone(), id.clone()));
            assert!(
                !acked || status == StatusCode::OK,
                "{id} was stored: {status}"
            );
        }
    }
    let after = db.stored_events().await;
    assert!(
        after.iter().all(|(_, _, n)| *n == 1),
        "a retry stored an event twice"
    );
    let after: HashSet<(String, String)> = after.into_iter().map(|(u, e, _)| (u, e)).collect();
    let sent_all: HashSet<(String, String)> = sent
        .iter()
        .flat_map(|s| s.acknowledged.iter().chain(&s.in_doubt).cloned())
        .collect();
    assert_eq!(after, sent_all, "stored is not what was sent");
    let in_doubt = sent.iter().filter(|s| s.in_doubt.is_some()).count();
    eprintln!(
        "{test}: {} events acknowledged, {in_doubt} in doubt at the kill ({} of them stored before it); retried at the other replica: {created} created, {duplicates} duplicates; {} stored, each once",
        acknowledged.len(),
        stored.len() - acknowledged.len(),
        after.len()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn appends_from_three_replicas_at_once_are_all_trained() {
    let test = "appends_from_three_replicas_at_once_are_all_trained";
    let Some(db) = TestDatabase::create(test).await else {
        return;
    };
    const USERS: usize = 30;
    const EVENTS: usize = 30;
    const CLIENTS_PER_REPLICA: usize = 4;
    let api: Vec<Arc<Replica>> = (0..3)
        .map(|_| Arc::new(Replica::start(&db, "api", &[])))
        .collect();
    let quick = [
        ("TACTICIAN_LEARNERS", "additive"),
        ("TACTICIAN_HISTORY_WINDOW", "0"),
    ];
    let _worker = Replica::start(&db, "worker", &quick);
    let started = Instant::now();
    let mut clients = Vec::new();
    // Client k of replica r posts event i of user u when u ≡ k and i ≡ r: every user's
    // events arrive at the three replicas at once.
    for (r, replica) in api.iter().enumerate() {
        for k in 0..CLIENTS_PER_REPLICA {
            let replica = Arc::clone(replica);
            clients.push(tokio::spawn(async move {
                for i in (r..EVENTS).step_by(3) {
                    for u in (k..USERS).step_by(CLIENTS_PER_REPLICA) {
                        let (user, id) = (format!("u{u}"), format!("u{u}-{i}"));
                        let (status, body) = replica.feedback(&user, &event(&id, i)).await;
                        assert_eq!(status, StatusCode::CREATED, "{id}: {body}");
                    }
                }
            }));
        }
    }
    for c in clients {
        c.await.unwrap();
    }
    let posted = started.elapsed();
    for u in 0..USERS {
        let user = format!("u{u}");
        let model = settled(&api[u % 3], &user, EVENTS, Duration::from_secs(120)).await;
        assert_eq!(model["gate"]["span"]["events"], EVENTS, "{user}: {model}");
        let (trained, newest) = db.trained_through(&user).await;
        assert!(
            trained >= newest,
            "{user}: trained through {trained}, newest {newest}"
        );
    }
    eprintln!(
        "{test}: {} events of {USERS} users posted to 3 replicas by {} clients in {posted:?}; all trained {:?} after the last",
        USERS * EVENTS,
        3 * CLIENTS_PER_REPLICA,
        started.elapsed() - posted
    );
}

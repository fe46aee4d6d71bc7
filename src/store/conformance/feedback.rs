//! [`FeedbackLog`](crate::store::FeedbackLog)'s appends: an event is created once, a retry
//! is a duplicate of what was stored, another event under a used id or decision is a
//! conflict, and a run of appends, however they are batched, is answered as if each had been
//! appended alone. The log's reads are in [`log`].

mod log;

use std::collections::HashMap;
use std::sync::Arc;

use futures_util::future::join_all;

use super::fixtures::{event, incarnation, redeeming, untrained, user};
use super::{Subject, conformance};
use crate::domain::ids::EventId;
use crate::domain::policy_source::PolicySource;
use crate::domain::timestamp::Timestamp;
use crate::store::feedback::{NewFeedback, StoredFeedback, TrainingData};
use crate::store::{Appended, Store};

/// The event as the store should return it, from what was sent.
fn as_stored(f: &NewFeedback) -> StoredFeedback {
    StoredFeedback {
        event_id: f.event_id.to_string(),
        user_id: f.user_id.to_string(),
        decision_id: f.decision_id.clone(),
        context: f.context,
        action: f.action,
        reward: f.reward,
        propensity: f.propensity,
        policy_source: f.policy_source,
        model_version: f.model_version,
        occurred_at: f.occurred_at,
        received_at: f.received_at,
    }
}

/// What an append did, in a word and the event it names (or the reason).
fn outcome(a: &Appended<StoredFeedback>) -> String {
    match a {
        Appended::Created(f) => format!("created {}/{}", f.user_id, f.event_id),
        Appended::Duplicate(f) => format!("duplicate {}/{}", f.user_id, f.event_id),
        Appended::Conflict(why) => format!("conflict: {why}"),
        Appended::Refused(why) => format!("refused: {why}"),
    }
}

/// The stored event `user`/`id` and its fingerprint.
async fn read(store: &dyn Store, u: &str, id: &str) -> Option<(StoredFeedback, Vec<u8>)> {
    let id = EventId::parse(id).unwrap();
    store.stored_feedback(&user(u), &id).await.unwrap()
}

/// Every stored event id of `user`, in stored order (the user must have untrained events).
async fn stored_ids(store: &dyn Store, u: &str) -> Vec<String> {
    let job = super::fixtures::job(u, incarnation(store, u).await, i64::MAX);
    let data: TrainingData = store.training_data(&job).await.unwrap().unwrap();
    data.events.into_iter().map(|(id, _)| id).collect()
}

/// A new event is durable as it was sent: the answer, a later read and another store on the
/// same database return its fields, the fingerprint is kept, and an event id names an event
/// of its own user only.
async fn a_new_event_is_created_and_read_back_as_sent(s: Subject) {
    let sent = redeeming("u1", "e1", 1_000, "d1", 0.25);
    let plain = event("u1", "e2", 2_000);
    let created = s.store.append_feedback(sent.clone()).await.unwrap();
    assert_eq!(created, Appended::Created(as_stored(&sent)));
    let created = s.store.append_feedback(plain.clone()).await.unwrap();
    assert_eq!(created, Appended::Created(as_stored(&plain)));

    let (stored, fingerprint) = read(&*s.store, "u1", "e1").await.expect("stored");
    assert_eq!(stored, as_stored(&sent));
    assert_eq!(stored.policy_source, Some(PolicySource::Personal));
    assert_eq!(fingerprint, sent.fingerprint.to_vec());
    let (stored, _) = read(&*s.store, "u1", "e2").await.expect("stored");
    assert_eq!(stored, as_stored(&plain));
    assert_eq!((stored.decision_id, stored.model_version), (None, None));

    assert_eq!(read(&*s.store, "u1", "e3").await, None, "never sent");
    assert_eq!(read(&*s.store, "u2", "e1").await, None, "another user's id");
    let other = s.reopen().await;
    assert_eq!(
        read(&*other, "u1", "e1").await.map(|(f, _)| f),
        Some(as_stored(&sent))
    );
}

/// A retry (the same fingerprint, or a legacy one of the same fields) is a duplicate of the
/// event stored first, whenever it arrives, even when the event redeemed a decision; the log
/// keeps the event once.
async fn a_retry_with_the_same_fields_is_a_duplicate_of_the_stored_event(s: Subject) {
    let first = redeeming("u1", "e1", 1_000, "d1", 0.5);
    s.store.append_feedback(first.clone()).await.unwrap();
    let retry = NewFeedback {
        received_at: Timestamp::from_unix_ms(9_000),
        ..first.clone()
    };
    let answer = s.store.append_feedback(retry).await.unwrap();
    assert_eq!(answer, Appended::Duplicate(as_stored(&first)));
    let signed_before = NewFeedback {
        fingerprint: [7; 32],
        legacy_fingerprints: vec![[6; 32], first.fingerprint],
        ..first.clone()
    };
    let answer = s.store.append_feedback(signed_before).await.unwrap();
    assert_eq!(answer, Appended::Duplicate(as_stored(&first)));

    let (stored, fingerprint) = read(&*s.store, "u1", "e1").await.unwrap();
    assert_eq!(stored.received_at, first.received_at, "the first one stays");
    assert_eq!(fingerprint, first.fingerprint.to_vec());
    assert_eq!(untrained(&*s.store).await.len(), 1);
    let model = s.store.user_model(&user("u1")).await.unwrap().unwrap();
    assert_eq!(model.feedback_events, 1);
}

/// An event id stored before with other fields is a conflict that changes nothing; the same
/// id is free for another user.
async fn an_event_id_stored_with_other_fields_is_a_conflict(s: Subject) {
    let first = event("u1", "e1", 1_000);
    s.store.append_feedback(first.clone()).await.unwrap();
    let other_fields = NewFeedback {
        fingerprint: [9; 32],
        legacy_fingerprints: vec![[8; 32]],
        ..event("u1", "e1", 2_001)
    };
    let answer = s.store.append_feedback(other_fields).await.unwrap();
    assert!(
        matches!(&answer, Appended::Conflict(why) if why.contains("e1")),
        "{}",
        outcome(&answer)
    );
    let (stored, fingerprint) = read(&*s.store, "u1", "e1").await.unwrap();
    assert_eq!(stored, as_stored(&first));
    assert_eq!(fingerprint, first.fingerprint.to_vec());

    let theirs = event("u2", "e1", 3_000);
    let answer = s.store.append_feedback(theirs.clone()).await.unwrap();
    assert_eq!(answer, Appended::Created(as_stored(&theirs)));
    assert_eq!(untrained(&*s.store).await.len(), 2);
}

/// A decision counts once per user: a second event redeeming it is a conflict naming the
/// first and is not stored; another user's decision of the same id is theirs.
async fn a_decision_redeemed_twice_is_a_conflict(s: Subject) {
    let first = redeeming("u1", "e1", 1_000, "d1", 0.5);
    s.store.append_feedback(first).await.unwrap();
    let again = redeeming("u1", "e2", 2_000, "d1", 0.5);
    let answer = s.store.append_feedback(again).await.unwrap();
    assert!(
        matches!(&answer, Appended::Conflict(why) if why.contains("e1")),
        "{}",
        outcome(&answer)
    );
    assert_eq!(read(&*s.store, "u1", "e2").await, None);

    let theirs = redeeming("u2", "e1", 3_000, "d1", 0.5);
    let answer = s.store.append_feedback(theirs.clone()).await.unwrap();
    assert_eq!(answer, Appended::Created(as_stored(&theirs)));
    let next = redeeming("u1", "e3", 4_000, "d2", 0.5);
    let answer = s.store.append_feedback(next.clone()).await.unwrap();
    assert_eq!(answer, Appended::Created(as_stored(&next)));
    assert_eq!(stored_ids(&*s.store, "u1").await, ["e1", "e3"]);
}

/// Appends sent together in order, which the store may commit as one run: every answer is
/// what appending them one by one would give (a later event sees the earlier ones), only the
/// events that went in are stored, in order, and each new user gets a life of its own.
async fn a_run_of_appends_is_answered_as_if_appended_one_by_one(s: Subject) {
    let other_fields = NewFeedback {
        fingerprint: [9; 32],
        ..event("b", "e1", 60)
    };
    let runs = [
        vec![
            event("a", "e1", 10),
            event("b", "e1", 20),
            event("a", "e1", 10),
            redeeming("a", "e2", 30, "d1", 0.5),
            redeeming("a", "e33", 40, "d1", 0.5),
            other_fields,
        ],
        vec![
            event("c", "e1", 50),
            event("a", "e1", 10),
            event("d", "e1", 70),
        ],
        vec![event("e", "e1", 80), event("c", "e2", 90)],
    ];
    let mut answers = Vec::new();
    for run in &runs {
        let appends = run.iter().map(|f| s.store.append_feedback(f.clone()));
        answers.extend(
            join_all(appends)
                .await
                .into_iter()
                .map(|a| outcome(&a.unwrap())),
        );
    }
    assert_eq!(
        answers,
        [
            "created a/e1",
            "created b/e1",
            "duplicate a/e1",
            "created a/e2",
            "conflict: the decision was already redeemed by event e2",
            "conflict: event_id e1 was already stored with other fields",
            "created c/e1",
            "duplicate a/e1",
            "created d/e1",
            "created e/e1",
            "created c/e2",
        ]
    );
    // The log holds the created events once each, in the order they were sent.
    let log = untrained(&*s.store).await;
    let order: Vec<(String, i64)> = log
        .iter()
        .map(|e| (e.user_id.to_string(), e.received_ms - 5))
        .collect();
    let expected = [
        ("a", 10),
        ("b", 20),
        ("a", 30),
        ("c", 50),
        ("d", 70),
        ("e", 80),
        ("c", 90),
    ];
    let expected: Vec<(String, i64)> = expected
        .iter()
        .map(|(u, ms)| (u.to_string(), *ms))
        .collect();
    assert_eq!(order, expected);
    assert!(log.windows(2).all(|w| w[0].seq < w[1].seq));
    assert_eq!(stored_ids(&*s.store, "a").await, ["e1", "e2"]);
    assert_eq!(
        read(&*s.store, "b", "e1").await.unwrap().1,
        runs[0][1].fingerprint.to_vec()
    );
    let mut lives = HashMap::new();
    for e in &log {
        assert_eq!(
            *lives.entry(e.user_id.to_string()).or_insert(e.incarnation),
            e.incarnation
        );
    }
    let mut distinct: Vec<i64> = lives.values().copied().collect();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(distinct.len(), 5, "a life per user: {lives:?}");
}

/// Many tasks appending at once, for several users, retries, clashing ids and decisions
/// among them: each is answered as if it had been appended alone (of two sends of one event,
/// one creates and the other is its duplicate; of two clashing ones, exactly one is stored
/// and the other is a conflict), and the log holds exactly the created events, once each.
async fn concurrent_appends_from_many_tasks_are_each_answered_correctly(s: Subject) {
    const USERS: usize = 6;
    const FRESH: usize = 5;
    let mut sends: Vec<(String, NewFeedback)> = Vec::new();
    for u in 0..USERS {
        let name = format!("u{u}");
        let ms = |i: usize| (u * 100 + i) as i64;
        for i in 0..FRESH {
            let f = event(&name, &format!("e{i}"), ms(i));
            sends.push((format!("{name} fresh"), f));
        }
        for _ in 0..2 {
            sends.push((format!("{name} dup"), event(&name, "dup", ms(10))));
        }
        for k in 0..2u8 {
            let clash = NewFeedback {
                fingerprint: [k + 1; 32],
                ..event(&name, "clash", ms(20 + usize::from(k)))
            };
            sends.push((format!("{name} clash"), clash));
        }
        for k in 0..2 {
            let r = redeeming(&name, &format!("r{k}"), ms(30 + k), "d", 0.5);
            sends.push((format!("{name} decision"), r));
        }
    }
    let start = Arc::new(tokio::sync::Barrier::new(sends.len()));
    let tasks: Vec<_> = sends
        .into_iter()
        .map(|(label, f)| {
            let (store, start) = (s.store.clone(), start.clone());
            tokio::spawn(async move {
                start.wait().await;
                let answer = store.append_feedback(f.clone()).await.unwrap();
                (label, f, answer)
            })
        })
        .collect();
    let mut by_label: HashMap<String, Vec<(NewFeedback, Appended<StoredFeedback>)>> =
        HashMap::new();
    for task in tasks {
        let (label, f, answer) = task.await.unwrap();
        by_label.entry(label).or_default().push((f, answer));
    }

    for u in 0..USERS {
        let name = format!("u{u}");
        for (f, answer) in &by_label[&format!("{name} fresh")] {
            assert_eq!(answer, &Appended::Created(as_stored(f)));
        }
        let dup = &by_label[&format!("{name} dup")];
        let created = dup
            .iter()
            .filter(|(_, a)| matches!(a, Appended::Created(_)));
        assert_eq!(created.count(), 1, "{name}: one of two sends creates");
        for (f, answer) in dup {
            assert!(
                matches!(answer, Appended::Created(x) | Appended::Duplicate(x) if *x == as_stored(f)),
                "{name}: {}",
                outcome(answer)
            );
        }
        for kind in ["clash", "decision"] {
            let pair = &by_label[&format!("{name} {kind}")];
            let winners: Vec<&NewFeedback> = pair
                .iter()
                .filter(|(f, a)| *a == Appended::Created(as_stored(f)))
                .map(|(f, _)| f)
                .collect();
            let conflicts = pair
                .iter()
                .filter(|(_, a)| matches!(a, Appended::Conflict(_)));
            assert_eq!(
                (winners.len(), conflicts.count()),
                (1, 1),
                "{name} {kind}: {pair:?}"
            );
            let (stored, fingerprint) = read(&*s.store, &name, winners[0].event_id.as_str())
                .await
                .unwrap();
            assert_eq!(stored, as_stored(winners[0]));
            assert_eq!(fingerprint, winners[0].fingerprint.to_vec());
        }
        let ids = stored_ids(&*s.store, &name).await;
        assert_eq!(ids.len(), FRESH + 3, "{name}: {ids:?}");
        let model = s.store.user_model(&user(&name)).await.unwrap().unwrap();
        assert_eq!(model.feedback_events, (FRESH + 3) as i64);
    }
    let log = untrained(&*s.store).await;
    assert_eq!(log.len(), USERS * (FRESH + 3));
    assert!(log.windows(2).all(|w| w[0].seq < w[1].seq), "one seq each");
}

conformance!(
    a_new_event_is_created_and_read_back_as_sent,
    a_retry_with_the_same_fields_is_a_duplicate_of_the_stored_event,
    an_event_id_stored_with_other_fields_is_a_conflict,
    a_decision_redeemed_twice_is_a_conflict,
    a_run_of_appends_is_answered_as_if_appended_one_by_one,
    concurrent_appends_from_many_tasks_are_each_answered_correctly,
);

//! [`Users`](crate::store::Users): the user list and its pages, erasure (everything gone,
//! `hmi` tokens revoked, reported, old decisions refused) and bulk import.

use super::fixtures::{
    changes, context, demonstration, event, gate_run, incarnation, job, job_for, model, published,
    redeeming, report, token, untrained, user,
};
use super::{Subject, conformance};
use crate::domain::action::{Action, Reward};
use crate::domain::ids::EventId;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::gate::Verdict;
use crate::store::feedback::NewFeedback;
use crate::store::models::ServedPolicy;
use crate::store::users::{UserImport, UserPrefix};
use crate::store::{Appended, Change};

/// Users are listed sorted by id in pages after a given id, each with their feedback count,
/// their latest gate run and their published version; a user with only demonstrations is a
/// user too.
async fn users_are_listed_by_id_in_pages(s: Subject) {
    for (u, id) in [
        ("c", "e1"),
        ("a", "e1"),
        ("d", "e1"),
        ("c", "e2"),
        ("b", "e1"),
    ] {
        s.store.append_feedback(event(u, id, 10)).await.unwrap();
    }
    s.store
        .append_demonstration(demonstration("e", "d1", 10))
        .await
        .unwrap();
    let passed = gate_run(job_for(&*s.store, "b").await, Verdict::Passed, Some(0.5));
    s.store.record_gate(passed.clone()).await.unwrap();
    let gated = gate_run(job_for(&*s.store, "c").await, Verdict::Gated, Some(0.25));
    s.store.record_gate(gated.clone()).await.unwrap();

    let listed = s.store.users(None, &UserPrefix::any(), 10).await.unwrap();
    let ids: Vec<(&str, i64)> = listed
        .iter()
        .map(|r| (r.user_id.as_str(), r.feedback_events))
        .collect();
    assert_eq!(ids, [("a", 1), ("b", 1), ("c", 2), ("d", 1), ("e", 0)]);
    let page = |after: Option<&str>| {
        let store = s.store.clone();
        let after = after.map(user);
        async move {
            let rows = store
                .users(after.as_ref(), &UserPrefix::any(), 2)
                .await
                .unwrap();
            rows.iter()
                .map(|r| r.user_id.to_string())
                .collect::<Vec<_>>()
        }
    };
    assert_eq!(page(None).await, ["a", "b"]);
    assert_eq!(page(Some("b")).await, ["c", "d"]);
    assert_eq!(page(Some("d")).await, ["e"]);
    assert!(page(Some("e")).await.is_empty());

    let (a, b, c) = (&listed[0], &listed[1], &listed[2]);
    assert_eq!((a.gate.clone(), a.active.clone()), (None, None));
    let b_gate = b.gate.clone().expect("b's gate run");
    assert_eq!(
        (b_gate.verdict, b_gate.reasons),
        (Verdict::Passed, passed.reasons)
    );
    assert_eq!(b_gate.evaluated_at, passed.evaluated_at);
    let b_active = b.active.clone().expect("b's published version");
    assert_eq!((b_active.version, b_active.published), (1, true));
    assert_eq!(
        (b_active.policy, b_active.report),
        (model(0.5), report(0.875))
    );
    assert_eq!(b_active.feedback_events, passed.feedback_events);
    assert_eq!(c.gate.as_ref().map(|g| g.verdict), Some(Verdict::Gated));
    assert_eq!(c.active, None, "a gated candidate is not published");
}

/// Erasing a user deletes every row stored for them (feedback, demonstrations, versions,
/// gate record, the published model, the place in the population pool), revokes their
/// `hmi` tokens and no one else's, and reports `Change::Erased` after what came before;
/// other users keep everything, and erasing again finds nothing.
async fn erasing_a_user_removes_everything_and_revokes_their_hmi_tokens(s: Subject) {
    for u in ["u", "v"] {
        s.store.append_feedback(event(u, "e1", 10)).await.unwrap();
        s.store
            .append_feedback(redeeming(u, "e2", 20, "d1", 0.5))
            .await
            .unwrap();
        s.store
            .append_demonstration(demonstration(u, "d1", 30))
            .await
            .unwrap();
        let run = gate_run(job_for(&*s.store, u).await, Verdict::Passed, Some(0.5));
        s.store.record_gate(run).await.unwrap();
    }
    s.store.append_feedback(event("u", "e3", 40)).await.unwrap();
    let old = job_for(&*s.store, "u").await;
    for (id, role, bound, secret) in [
        ("hmi-u", Role::Hmi, Some("u"), 1),
        ("hmi-v", Role::Hmi, Some("v"), 2),
        ("admin", Role::Admin, None, 3),
    ] {
        s.store
            .create_token(token(id, role, bound, secret))
            .await
            .unwrap();
    }
    let version_before = s.store.tokens_version().await.unwrap();

    let u = user("u");
    assert!(s.store.erase_user(&u).await.unwrap());
    let listed: Vec<String> = s
        .store
        .users(None, &UserPrefix::any(), 10)
        .await
        .unwrap()
        .iter()
        .map(|r| r.user_id.to_string())
        .collect();
    assert_eq!(listed, ["v"]);
    assert!(s.store.user_model(&u).await.unwrap().is_none());
    assert_eq!(s.store.active_policy(&u).await.unwrap(), None);
    assert!(s.store.versions(&u, None, 10).await.unwrap().is_empty());
    for id in ["e1", "e2", "e3"] {
        let id = EventId::parse(id).unwrap();
        assert!(s.store.stored_feedback(&u, &id).await.unwrap().is_none());
    }
    assert_eq!(s.store.training_data(&old).await.unwrap(), None);
    let demos = s
        .store
        .demonstrations(std::slice::from_ref(&u))
        .await
        .unwrap();
    assert_eq!(demos, [(u.clone(), Vec::new())]);
    assert_eq!(
        s.store.users_with_demonstrations(10).await.unwrap(),
        [user("v")]
    );
    let served: Vec<String> = s
        .store
        .active_policies(None, 10)
        .await
        .unwrap()
        .into_iter()
        .map(|(u, _)| u.to_string())
        .collect();
    assert_eq!(served, ["v"]);
    let pool = s.store.population_inputs().await.unwrap();
    assert_eq!(
        pool.iter().map(|i| i.user_id.as_str()).collect::<Vec<_>>(),
        ["v"]
    );
    assert!(untrained(&*s.store).await.is_empty());
    assert_eq!(s.store.pending_retrains().await.unwrap(), 0);

    let mut tokens = s.store.list_tokens().await.unwrap();
    tokens.sort_by(|a, b| a.id.cmp(&b.id));
    let revoked: Vec<(&str, bool)> = tokens
        .iter()
        .map(|t| (t.id.as_str(), t.revoked_at.is_some()))
        .collect();
    assert_eq!(
        revoked,
        [("admin", false), ("hmi-u", true), ("hmi-v", false)]
    );
    assert_ne!(s.store.tokens_version().await.unwrap(), version_before);
    let reported = changes(&s);
    assert!(
        matches!(reported.last(), Some(Change::Erased(gone)) if *gone == u),
        "{reported:?}"
    );
    assert_eq!(published(&s).len(), 2, "the publications came before");

    let v = s.store.user_model(&user("v")).await.unwrap().unwrap();
    assert_eq!((v.feedback_events, v.demonstrations.len()), (2, 1));
    assert_eq!(v.active.map(|a| a.version), Some(1));
    assert!(!s.store.erase_user(&u).await.unwrap(), "nothing left");
    assert!(!s.store.erase_user(&user("never")).await.unwrap());
}

/// Feedback on a decision issued before its user was erased is refused (in the transaction
/// that would store it, so no erasure slips between a check and the append), stores nothing
/// and does not bring the user back; one issued after the erasure, or without a decision,
/// is stored.
async fn feedback_on_a_decision_issued_before_an_erasure_is_refused(s: Subject) {
    s.store
        .append_feedback(event("gone", "e1", 10))
        .await
        .unwrap();
    let before = Timestamp::unix_ms_now() - 1_000;
    let gone = user("gone");
    assert!(s.store.erase_user(&gone).await.unwrap());
    let after = Timestamp::unix_ms_now() + 1_000;
    let redeem = |id: &str, decision: &str, issued: i64| NewFeedback {
        issued_ms: Some(issued),
        ..redeeming("gone", id, 20, decision, 0.5)
    };
    let refused = s
        .store
        .append_feedback(redeem("e2", "d2", before))
        .await
        .unwrap();
    assert!(matches!(refused, Appended::Refused(_)), "{refused:?}");
    assert!(
        s.store
            .users(None, &UserPrefix::any(), 10)
            .await
            .unwrap()
            .is_empty(),
        "not re-created"
    );
    assert!(s.store.user_model(&gone).await.unwrap().is_none());
    let e2 = EventId::parse("e2").unwrap();
    assert!(s.store.stored_feedback(&gone, &e2).await.unwrap().is_none());

    let later = s
        .store
        .append_feedback(redeem("e3", "d3", after))
        .await
        .unwrap();
    assert!(
        matches!(&later, Appended::Created(f) if f.event_id == "e3"),
        "{later:?}"
    );
    let plain = s
        .store
        .append_feedback(event("gone", "e4", 30))
        .await
        .unwrap();
    assert!(
        matches!(&plain, Appended::Created(f) if f.event_id == "e4"),
        "{plain:?}"
    );
    let shown = s.store.user_model(&gone).await.unwrap().unwrap();
    assert_eq!(shown.feedback_events, 2);
}

/// Forgetting erasures removes those older than the given time (and says how many) and
/// keeps the newer: once forgotten, a decision issued before the erasure is accepted again.
async fn forgotten_erasures_refuse_nothing_any_more(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let issued = Timestamp::unix_ms_now() - 1_000;
    assert!(s.store.erase_user(&user("u")).await.unwrap());
    let redeem = |id: &str| NewFeedback {
        issued_ms: Some(issued),
        ..redeeming("u", id, 20, id, 0.5)
    };
    assert_eq!(s.store.forget_erasures(issued - 60_000).await.unwrap(), 0);
    let refused = s.store.append_feedback(redeem("e2")).await.unwrap();
    assert!(matches!(refused, Appended::Refused(_)), "{refused:?}");
    let later = Timestamp::unix_ms_now() + 60_000;
    assert_eq!(s.store.forget_erasures(later).await.unwrap(), 1);
    assert_eq!(s.store.forget_erasures(later).await.unwrap(), 0);
    let stored = s.store.append_feedback(redeem("e3")).await.unwrap();
    assert!(matches!(stored, Appended::Created(_)), "{stored:?}");
}

/// The imported feedback `id` with the context of `ms`.
fn trial(id: &str, ms: i64) -> (EventId, Feedback) {
    let feedback = Feedback {
        context: context(ms),
        action: Action::LaneChange,
        reward: Reward::Agree,
        propensity: None,
    };
    (EventId::parse(id).unwrap(), feedback)
}

/// An import with a model writes the events in order (leaving an event id already stored
/// as it was), counts them as trained, and publishes the model as version 1, reported as
/// `Change::Published`; the user's next event is the only one to train.
async fn an_import_with_a_model_stores_trained_events_and_publishes_version_1(s: Subject) {
    let existing = event("u", "old", 7);
    s.store.append_feedback(existing.clone()).await.unwrap();
    let feedback = vec![trial("old", 31), trial("i1", 1), trial("i2", 2)];
    let import = UserImport {
        user_id: user("u"),
        feedback: feedback.clone(),
        model: Some((model(0.5), report(0.75))),
        at: Timestamp::from_unix_ms(50_000),
    };
    s.store.import_user(import).await.unwrap();
    let u = user("u");
    let served = ServedPolicy {
        version: 1,
        policy: model(0.5),
    };
    assert_eq!(s.store.active_policy(&u).await.unwrap(), Some(served));
    assert_eq!(published(&s), [("u".to_string(), 1)]);
    let shown = s.store.user_model(&u).await.unwrap().unwrap();
    assert_eq!(
        shown.feedback_events, 3,
        "the stored id is not stored twice"
    );
    assert!(
        !shown.pending_retrain,
        "with a model the events count as trained"
    );
    let active = shown.active.expect("version 1 is published");
    assert_eq!((active.version, active.published), (1, true));
    assert_eq!((active.policy, active.report), (model(0.5), report(0.75)));
    let old = EventId::parse("old").unwrap();
    let (kept, _) = s.store.stored_feedback(&u, &old).await.unwrap().unwrap();
    assert_eq!(kept.context, existing.context, "left as it was");
    assert!(untrained(&*s.store).await.is_empty());
    assert_eq!(s.store.pending_retrains().await.unwrap(), 0);
    // The same import again, every id stored already: the events stay trained.
    let again = UserImport {
        user_id: user("u"),
        feedback: feedback.clone(),
        model: Some((model(0.5), report(0.75))),
        at: Timestamp::from_unix_ms(51_000),
    };
    s.store.import_user(again).await.unwrap();
    assert!(
        untrained(&*s.store).await.is_empty(),
        "a re-import trains nothing new"
    );

    s.store
        .append_feedback(event("u", "next", 60))
        .await
        .unwrap();
    assert_eq!(untrained(&*s.store).await.len(), 1);
    let everything = job("u", incarnation(&*s.store, "u").await, i64::MAX);
    let data = s.store.training_data(&everything).await.unwrap().unwrap();
    let ids: Vec<&str> = data.events.iter().map(|(id, _)| id.as_str()).collect();
    assert_eq!(ids, ["old", "i1", "i2", "next"]);
    assert_eq!(
        data.events[1..3],
        [("i1".into(), feedback[1].1), ("i2".into(), feedback[2].1)]
    );
    assert_eq!(data.published.map(|p| p.model), Some(model(0.5)));
}

/// An import without a model writes the events in order for the worker to train: they are
/// waiting in the log, and nothing is published or reported.
async fn an_import_without_a_model_leaves_its_events_to_the_worker(s: Subject) {
    let feedback = vec![trial("i1", 1), trial("i2", 2), trial("i3", 3)];
    let import = UserImport {
        user_id: user("v"),
        feedback: feedback.clone(),
        model: None,
        at: Timestamp::from_unix_ms(50_000),
    };
    s.store.import_user(import).await.unwrap();
    let v = user("v");
    assert_eq!(s.store.active_policy(&v).await.unwrap(), None);
    assert!(published(&s).is_empty());
    let shown = s.store.user_model(&v).await.unwrap().unwrap();
    assert_eq!((shown.feedback_events, shown.pending_retrain), (3, true));
    assert_eq!(untrained(&*s.store).await.len(), 3);
    assert_eq!(s.store.pending_retrains().await.unwrap(), 1);
    let data = s
        .store
        .training_data(&job_for(&*s.store, "v").await)
        .await
        .unwrap()
        .unwrap();
    let expected: Vec<(String, Feedback)> = feedback
        .iter()
        .map(|(id, f)| (id.to_string(), *f))
        .collect();
    assert_eq!(data.events, expected);
    assert_eq!(data.occurred_at, [Timestamp::from_unix_ms(50_000); 3]);
    let listed = s.store.users(None, &UserPrefix::any(), 10).await.unwrap();
    assert_eq!(
        listed
            .iter()
            .map(|r| r.user_id.as_str())
            .collect::<Vec<_>>(),
        ["v"]
    );
}

conformance!(
    users_are_listed_by_id_in_pages,
    erasing_a_user_removes_everything_and_revokes_their_hmi_tokens,
    feedback_on_a_decision_issued_before_an_erasure_is_refused,
    forgotten_erasures_refuse_nothing_any_more,
    an_import_with_a_model_stores_trained_events_and_publishes_version_1,
    an_import_without_a_model_leaves_its_events_to_the_worker,
);

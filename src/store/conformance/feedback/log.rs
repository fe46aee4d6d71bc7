//! [`FeedbackLog`](crate::store::FeedbackLog)'s reads: the untrained log the worker
//! schedules from, the retrain watermark, the waiting users, and a job's training data.

use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::gate::Verdict;
use crate::store::conformance::fixtures::{
    event, gate_run, incarnation, job, job_for, model, redeeming, report, seqs, span, user,
};
use crate::store::conformance::{Subject, conformance};
use crate::store::feedback::{NewFeedback, PublishedModel, UntrainedEvent};
use crate::store::models::GateRecorded;

fn rows(events: &[UntrainedEvent]) -> Vec<(i64, String, i64, i64)> {
    events
        .iter()
        .map(|e| (e.seq, e.user_id.to_string(), e.incarnation, e.received_ms))
        .collect()
}

/// The worker's schedule is built from this read alone: it returns every untrained event
/// after a seq, in seq order, with its user's incarnation and receipt time, skips what a
/// gate run covered, and reads a long log in bounded pieces without a gap; a covered user's
/// later event is untrained again.
async fn the_log_read_returns_untrained_events_in_order_in_bounded_pieces(s: Subject) {
    for (u, id, ms) in [
        ("a", "e1", 10),
        ("b", "e1", 20),
        ("a", "e2", 30),
        ("c", "e1", 40),
    ] {
        s.store.append_feedback(event(u, id, ms)).await.unwrap();
    }
    let first = s.store.untrained_feedback(0, 1_000).await.unwrap();
    let users: Vec<&str> = first.events.iter().map(|e| e.user_id.as_str()).collect();
    assert_eq!(users, ["a", "b", "a", "c"]);
    let received: Vec<i64> = first.events.iter().map(|e| e.received_ms).collect();
    assert_eq!(received, [15, 25, 35, 45]);
    assert!(first.events.windows(2).all(|w| w[0].seq < w[1].seq));
    let seq: Vec<i64> = first.events.iter().map(|e| e.seq).collect();
    let life: Vec<i64> = first.events.iter().map(|e| e.incarnation).collect();
    assert_eq!(life[0], life[2], "one life for a's events");
    assert!(life[0] != life[1] && life[1] != life[3] && life[0] != life[3]);
    let newest = seq[3];
    assert_eq!((first.read_through, first.more), (newest, false));

    // b's only event is covered by a gate run.
    let covered = s
        .store
        .record_gate(gate_run(
            job("b", life[1], seq[1]),
            Verdict::Collecting,
            None,
        ))
        .await
        .unwrap();
    assert!(matches!(covered, GateRecorded::Recorded { .. }));
    let expected = rows(&[0, 2, 3].map(|i| first.events[i].clone()));
    let all = s.store.untrained_feedback(0, 1_000).await.unwrap();
    assert_eq!(rows(&all.events), expected);
    assert_eq!((all.read_through, all.more), (newest, false));

    // Pieces of two seqs: each reads the seqs after `after` up to `after + 2` (fewer at the
    // log's end), says whether later ones are stored, and together they miss nothing.
    let (mut after, mut pieced) = (0, Vec::new());
    loop {
        let piece = s.store.untrained_feedback(after, 2).await.unwrap();
        let through = newest.min(after + 2);
        assert_eq!(
            (piece.read_through, piece.more),
            (through, newest > through)
        );
        let within: Vec<_> = expected
            .iter()
            .filter(|e| e.0 > after && e.0 <= through)
            .cloned()
            .collect();
        assert_eq!(rows(&piece.events), within, "after {after}");
        pieced.extend(piece.events);
        if !piece.more {
            break;
        }
        after = piece.read_through;
    }
    assert_eq!(rows(&pieced), expected);
    let none = s.store.untrained_feedback(newest, 2).await.unwrap();
    assert!(none.events.is_empty());
    assert_eq!((none.read_through, none.more), (newest, false));

    // Waiting users are those with an untrained event; the model endpoint agrees.
    assert_eq!(s.store.pending_retrains().await.unwrap(), 2);
    let a = s.store.user_model(&user("a")).await.unwrap().unwrap();
    assert!(a.pending_retrain);
    let b = s.store.user_model(&user("b")).await.unwrap().unwrap();
    assert!(!b.pending_retrain);

    s.store.append_feedback(event("b", "e2", 50)).await.unwrap();
    let later = s.store.untrained_feedback(newest, 1_000).await.unwrap();
    assert_eq!(rows(&later.events).len(), 1);
    assert_eq!(
        (
            later.events[0].user_id.as_str(),
            later.events[0].incarnation
        ),
        ("b", life[1])
    );
    assert!(later.events[0].seq > newest);
    assert_eq!(s.store.pending_retrains().await.unwrap(), 3);
}

/// The watermark starts at 0 in a new database, only moves up, and is durable: another
/// store on the database reads it, and cannot move it down either.
async fn the_retrain_watermark_only_moves_up(s: Subject) {
    assert_eq!(s.store.retrain_watermark().await.unwrap(), 0);
    s.store.advance_retrain_watermark(7).await.unwrap();
    s.store.advance_retrain_watermark(3).await.unwrap();
    assert_eq!(s.store.retrain_watermark().await.unwrap(), 7);
    s.store.advance_retrain_watermark(9).await.unwrap();
    assert_eq!(s.store.retrain_watermark().await.unwrap(), 9);
    let other = s.reopen().await;
    assert_eq!(other.retrain_watermark().await.unwrap(), 9);
    other.advance_retrain_watermark(5).await.unwrap();
    assert_eq!(other.retrain_watermark().await.unwrap(), 9);
    assert_eq!(s.store.retrain_watermark().await.unwrap(), 9);
}

/// A user waits for a retrain while some of their feedback is covered by no gate run: a
/// run covering all of it takes them off, a later event or a run that covered less keeps
/// them on, an erasure takes them off, and the watermark moving through trained events
/// changes nothing.
async fn pending_retrains_counts_users_with_feedback_no_gate_run_covered(s: Subject) {
    assert_eq!(s.store.pending_retrains().await.unwrap(), 0);
    for (u, id, ms) in [
        ("a", "e1", 10),
        ("a", "e2", 20),
        ("b", "e1", 30),
        ("c", "e1", 40),
    ] {
        s.store.append_feedback(event(u, id, ms)).await.unwrap();
    }
    assert_eq!(s.store.pending_retrains().await.unwrap(), 3);
    let a = job_for(&*s.store, "a").await;
    let a_through = a.covered_seq;
    s.store
        .record_gate(gate_run(a, Verdict::Collecting, None))
        .await
        .unwrap();
    assert_eq!(s.store.pending_retrains().await.unwrap(), 2);

    // b's run was claimed before b's event: it covered less than b has.
    let b = job_for(&*s.store, "b").await;
    let short = job("b", b.incarnation, b.covered_seq - 1);
    s.store
        .record_gate(gate_run(short, Verdict::Collecting, None))
        .await
        .unwrap();
    assert_eq!(s.store.pending_retrains().await.unwrap(), 2);
    let b_model = s.store.user_model(&user("b")).await.unwrap().unwrap();
    assert!(b_model.pending_retrain);

    s.store.append_feedback(event("a", "e3", 50)).await.unwrap();
    assert_eq!(s.store.pending_retrains().await.unwrap(), 3);
    assert!(s.store.erase_user(&user("c")).await.unwrap());
    assert_eq!(s.store.pending_retrains().await.unwrap(), 2);
    s.store.advance_retrain_watermark(a_through).await.unwrap();
    assert_eq!(s.store.pending_retrains().await.unwrap(), 2);
    assert_eq!(s.reopen().await.pending_retrains().await.unwrap(), 2);
}

/// The feedback the model will learn from, as stored.
fn learned(f: &NewFeedback, logged: Option<f64>) -> (String, Feedback) {
    let feedback = Feedback {
        context: f.context,
        action: f.action,
        reward: f.reward,
        propensity: logged,
    };
    (f.event_id.to_string(), feedback)
}

/// A job's training data is its user's events up to the seq it covers, in stored order,
/// with ids, occurrence times and the logged propensity (known only for a redeemed
/// decision), none of another user's; with the published model and the latest gate run's
/// span once there are any.
async fn training_data_is_the_jobs_events_in_stored_order_with_the_published_model(s: Subject) {
    let sent = [
        event("u", "e1", 100),
        redeeming("u", "e2", 200, "d1", 0.25),
        event("v", "e1", 250),
        redeeming("u", "e3", 300, "d2", 0.5),
        event("u", "e4", 400),
    ];
    for f in &sent {
        s.store.append_feedback(f.clone()).await.unwrap();
    }
    let u_seqs = seqs(&*s.store, "u").await;
    let life = incarnation(&*s.store, "u").await;
    let through_e3 = job("u", life, u_seqs[2]);
    let data = s.store.training_data(&through_e3).await.unwrap().unwrap();
    let expected = vec![
        learned(&sent[0], None),
        learned(&sent[1], Some(0.25)),
        learned(&sent[3], Some(0.5)),
    ];
    assert_eq!(data.events, expected);
    let at = |ms| Timestamp::from_unix_ms(ms);
    assert_eq!(data.occurred_at, [at(100), at(200), at(300)]);
    assert_eq!((data.published, data.latest_span), (None, None));

    let passed = gate_run(through_e3.clone(), Verdict::Passed, Some(0.5));
    s.store.record_gate(passed).await.unwrap();
    let whole = job("u", life, i64::MAX);
    let data = s.store.training_data(&whole).await.unwrap().unwrap();
    let ids: Vec<&str> = data.events.iter().map(|(id, _)| id.as_str()).collect();
    assert_eq!(ids, ["e1", "e2", "e3", "e4"]);
    assert_eq!(data.occurred_at.len(), 4);
    let published = PublishedModel {
        model: model(0.5),
        report: report(0.875),
    };
    assert_eq!(data.published, Some(published.clone()));
    assert_eq!(data.latest_span, Some(span("e1", 20)));

    // A gated run after it keeps the model published and records its own span.
    let gated = crate::store::models::GateRecord {
        span: Some(span("e3", 2)),
        ..gate_run(whole.clone(), Verdict::Gated, Some(0.75))
    };
    s.store.record_gate(gated).await.unwrap();
    let data = s.store.training_data(&whole).await.unwrap().unwrap();
    assert_eq!(data.published, Some(published));
    assert_eq!(data.latest_span, Some(span("e3", 2)));
}

/// A job of a life that is over reads nothing: `None` once its user is erased, and still
/// `None` after the user comes back, whose new life reads only its own events; an unknown
/// user is gone too.
async fn training_data_is_none_for_a_gone_incarnation(s: Subject) {
    s.store
        .append_feedback(event("u", "e1", 100))
        .await
        .unwrap();
    let old = job_for(&*s.store, "u").await;
    assert!(s.store.training_data(&old).await.unwrap().is_some());
    assert!(s.store.erase_user(&user("u")).await.unwrap());
    assert_eq!(s.store.training_data(&old).await.unwrap(), None);

    s.store
        .append_feedback(event("u", "e2", 200))
        .await
        .unwrap();
    let new = job("u", incarnation(&*s.store, "u").await, i64::MAX);
    assert_ne!(new.incarnation, old.incarnation, "a new life");
    let stale = job("u", old.incarnation, i64::MAX);
    assert_eq!(s.store.training_data(&stale).await.unwrap(), None);
    let data = s.store.training_data(&new).await.unwrap().unwrap();
    let ids: Vec<&str> = data.events.iter().map(|(id, _)| id.as_str()).collect();
    assert_eq!(ids, ["e2"]);
    let nobody = job("nobody", new.incarnation, i64::MAX);
    assert_eq!(s.store.training_data(&nobody).await.unwrap(), None);
}

conformance!(
    the_log_read_returns_untrained_events_in_order_in_bounded_pieces,
    the_retrain_watermark_only_moves_up,
    pending_retrains_counts_users_with_feedback_no_gate_run_covered,
    training_data_is_the_jobs_events_in_stored_order_with_the_published_model,
    training_data_is_none_for_a_gone_incarnation,
);

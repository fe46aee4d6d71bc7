//! [`Models`](crate::store::Models): recording gate runs (the candidate as a version, the
//! verdict, the publication), the versions kept and their pages, what the model endpoint
//! shows, and the published policies the serving cache warms from.

use super::fixtures::{event, gate_run, job, job_for, model, published, report, user};
use super::{Subject, conformance};
use crate::learn::gate::Verdict;
use crate::store::models::{GateRecord, GateRecorded, GateState, ServedPolicy, VersionRow};
use crate::store::users::UserPrefix;

/// The version a recorded gate run with a candidate of `w` stored as `version`.
fn version_row(r: &GateRecord, version: i64, w: f64, published: bool) -> VersionRow {
    VersionRow {
        version,
        trained_at: r.evaluated_at,
        published,
        verdict: r.verdict,
        reasons: r.reasons.clone(),
        feedback_events: r.feedback_events,
        consistency_ratio: r.consistency_ratio,
        policy: model(w),
        report: report(0.875),
    }
}

/// The gate state a recorded gate run left.
fn gate_state(r: &GateRecord) -> GateState {
    GateState {
        verdict: r.verdict,
        reasons: r.reasons.clone(),
        consistency_ratio: r.consistency_ratio,
        span: r.span.clone(),
        evaluated_at: r.evaluated_at,
    }
}

fn served(version: i64, w: f64) -> ServedPolicy {
    ServedPolicy {
        version,
        policy: model(w),
    }
}

/// A passed candidate becomes version 1 and the active policy, is reported as
/// `Change::Published` with its model, and the model endpoint shows it, the gate run and no
/// waiting retrain; a later passed run publishes version 2 over it, reported after it, and
/// another store on the database serves that one.
async fn a_passed_candidate_becomes_the_active_policy_and_is_reported(s: Subject) {
    for (id, ms) in [("e1", 10), ("e2", 20)] {
        s.store.append_feedback(event("u", id, ms)).await.unwrap();
    }
    let first = gate_run(job_for(&*s.store, "u").await, Verdict::Passed, Some(0.5));
    let recorded = s.store.record_gate(first.clone()).await.unwrap();
    let expected = GateRecorded::Recorded {
        version: Some(1),
        published: true,
    };
    assert_eq!(recorded, expected);
    let u = user("u");
    assert_eq!(
        s.store.active_policy(&u).await.unwrap(),
        Some(served(1, 0.5))
    );
    let reported = super::fixtures::changes(&s);
    assert!(
        matches!(reported.as_slice(), [crate::store::Change::Published { user_id, policy }]
            if *user_id == u && *policy == served(1, 0.5)),
        "{reported:?}"
    );
    let shown = s.store.user_model(&u).await.unwrap().unwrap();
    let v1 = version_row(&first, 1, 0.5, true);
    assert_eq!(shown.active, Some(v1.clone()));
    assert_eq!(shown.latest, Some(v1.clone()));
    assert_eq!(shown.gate, Some(gate_state(&first)));
    assert_eq!(shown.feedback_events, 2);
    assert!(!shown.pending_retrain);

    s.store.append_feedback(event("u", "e3", 30)).await.unwrap();
    let second = gate_run(job_for(&*s.store, "u").await, Verdict::Passed, Some(0.25));
    let recorded = s.store.record_gate(second.clone()).await.unwrap();
    let expected = GateRecorded::Recorded {
        version: Some(2),
        published: true,
    };
    assert_eq!(recorded, expected);
    assert_eq!(
        s.store.active_policy(&u).await.unwrap(),
        Some(served(2, 0.25))
    );
    assert_eq!(published(&s), [("u".to_string(), 1), ("u".to_string(), 2)]);
    let versions = s.store.versions(&u, None, 10).await.unwrap();
    assert_eq!(versions, [version_row(&second, 2, 0.25, true), v1]);
    let other = s.reopen().await;
    assert_eq!(
        other.active_policy(&u).await.unwrap(),
        Some(served(2, 0.25))
    );
}

/// A gated candidate is kept as the next version, not published and not reported: the
/// active policy stays, the model endpoint shows it as the latest candidate and the gate
/// run's verdict; a collecting run trains no version but is the latest gate run.
async fn a_gated_candidate_is_recorded_as_a_version_but_not_published(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let first = gate_run(job_for(&*s.store, "u").await, Verdict::Passed, Some(0.5));
    s.store.record_gate(first.clone()).await.unwrap();
    s.store.append_feedback(event("u", "e2", 20)).await.unwrap();
    let gated = gate_run(job_for(&*s.store, "u").await, Verdict::Gated, Some(0.75));
    let recorded = s.store.record_gate(gated.clone()).await.unwrap();
    let expected = GateRecorded::Recorded {
        version: Some(2),
        published: false,
    };
    assert_eq!(recorded, expected);
    let u = user("u");
    assert_eq!(
        s.store.active_policy(&u).await.unwrap(),
        Some(served(1, 0.5))
    );
    assert_eq!(published(&s), [("u".to_string(), 1)], "only the passed one");
    let shown = s.store.user_model(&u).await.unwrap().unwrap();
    assert_eq!(shown.active, Some(version_row(&first, 1, 0.5, true)));
    assert_eq!(shown.latest, Some(version_row(&gated, 2, 0.75, false)));
    assert_eq!(shown.gate, Some(gate_state(&gated)));
    assert!(!shown.pending_retrain, "the gated run covered the events");

    s.store.append_feedback(event("u", "e3", 30)).await.unwrap();
    let collecting = gate_run(job_for(&*s.store, "u").await, Verdict::Collecting, None);
    let recorded = s.store.record_gate(collecting.clone()).await.unwrap();
    let expected = GateRecorded::Recorded {
        version: None,
        published: false,
    };
    assert_eq!(recorded, expected);
    let shown = s.store.user_model(&u).await.unwrap().unwrap();
    assert_eq!(shown.latest, Some(version_row(&gated, 2, 0.75, false)));
    assert_eq!(shown.gate, Some(gate_state(&collecting)));
    assert_eq!(s.store.versions(&u, None, 10).await.unwrap().len(), 2);
    assert_eq!(
        s.store.active_policy(&u).await.unwrap(),
        Some(served(1, 0.5))
    );
}

/// A gate run for a life that is over (the user erased, or erased and back) writes nothing
/// and says `Gone`: no version, no policy, no gate state, no change, and the new life's
/// event still waits; the new life's own run records from version 1.
async fn a_gate_run_for_a_stale_incarnation_is_gone_and_writes_nothing(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let old = job_for(&*s.store, "u").await;
    let u = user("u");
    assert!(s.store.erase_user(&u).await.unwrap());
    let run = gate_run(old.clone(), Verdict::Passed, Some(0.5));
    assert_eq!(
        s.store.record_gate(run.clone()).await.unwrap(),
        GateRecorded::Gone
    );
    assert!(
        s.store.user_model(&u).await.unwrap().is_none(),
        "not re-created"
    );

    s.store.append_feedback(event("u", "e2", 20)).await.unwrap();
    let new = job_for(&*s.store, "u").await;
    assert_ne!(new.incarnation, old.incarnation);
    let stale = GateRecord {
        job: job("u", old.incarnation, new.covered_seq),
        ..run
    };
    assert_eq!(
        s.store.record_gate(stale).await.unwrap(),
        GateRecorded::Gone
    );
    assert!(s.store.versions(&u, None, 10).await.unwrap().is_empty());
    assert_eq!(s.store.active_policy(&u).await.unwrap(), None);
    let shown = s.store.user_model(&u).await.unwrap().unwrap();
    assert_eq!((shown.gate, shown.active, shown.latest), (None, None, None));
    assert!(shown.pending_retrain);
    assert_eq!(s.store.pending_retrains().await.unwrap(), 1);
    assert!(published(&s).is_empty());

    let current = gate_run(new, Verdict::Passed, Some(0.25));
    let recorded = s.store.record_gate(current).await.unwrap();
    let expected = GateRecorded::Recorded {
        version: Some(1),
        published: true,
    };
    assert_eq!(recorded, expected);
    assert_eq!(published(&s), [("u".to_string(), 1)]);
}

/// Versions page newest first: at most `limit`, each page below the `before` of the last
/// one, until none is left; every user numbers their own from 1.
async fn versions_page_newest_first_below_before(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    s.store.append_feedback(event("v", "e1", 20)).await.unwrap();
    let u_job = job_for(&*s.store, "u").await;
    for i in 1..=5 {
        let verdict = if i == 2 {
            Verdict::Passed
        } else {
            Verdict::Gated
        };
        let w = f64::from(i) / 8.0;
        let run = gate_run(u_job.clone(), verdict, Some(w));
        s.store.record_gate(run).await.unwrap();
    }
    let u = user("u");
    let page = |before, limit| {
        let store = s.store.clone();
        let u = u.clone();
        async move {
            let rows = store.versions(&u, before, limit).await.unwrap();
            rows.iter()
                .map(|v| {
                    (
                        v.version,
                        v.published,
                        v.policy == model(v.version as f64 / 8.0),
                    )
                })
                .collect::<Vec<_>>()
        }
    };
    let t = true;
    assert_eq!(page(None, 2).await, [(5, false, t), (4, false, t)]);
    assert_eq!(page(Some(4), 2).await, [(3, false, t), (2, true, t)]);
    assert_eq!(page(Some(2), 10).await, [(1, false, t)]);
    assert!(page(Some(1), 10).await.is_empty());

    let v_run = gate_run(job_for(&*s.store, "v").await, Verdict::Gated, Some(0.5));
    let recorded = s.store.record_gate(v_run).await.unwrap();
    let expected = GateRecorded::Recorded {
        version: Some(1),
        published: false,
    };
    assert_eq!(recorded, expected);
    assert_eq!(
        s.store.versions(&user("v"), None, 10).await.unwrap().len(),
        1
    );
    assert_eq!(page(None, 10).await.len(), 5);
}

/// A user keeps the newest 50 versions and the active one, however old: older candidates
/// are dropped as new ones come.
async fn the_newest_fifty_versions_and_the_active_one_are_kept(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let j = job_for(&*s.store, "u").await;
    s.store
        .record_gate(gate_run(j.clone(), Verdict::Passed, Some(0.5)))
        .await
        .unwrap();
    for _ in 0..55 {
        let run = gate_run(j.clone(), Verdict::Gated, Some(0.25));
        s.store.record_gate(run).await.unwrap();
    }
    let u = user("u");
    let kept: Vec<i64> = s
        .store
        .versions(&u, None, 100)
        .await
        .unwrap()
        .iter()
        .map(|v| v.version)
        .collect();
    let mut expected: Vec<i64> = (7..=56).rev().collect();
    expected.push(1);
    assert_eq!(kept, expected);
    let shown = s.store.user_model(&u).await.unwrap().unwrap();
    assert_eq!(shown.active.map(|v| v.version), Some(1));
    assert_eq!(shown.latest.map(|v| v.version), Some(56));
    assert_eq!(
        s.store.active_policy(&u).await.unwrap(),
        Some(served(1, 0.5))
    );
}

/// A user's gate record comes with their first gate run; before it, the user is listed and
/// described from their feedback alone, and an unknown user is not described at all.
async fn a_user_without_a_gate_run_yet_is_listed_and_described(s: Subject) {
    s.store
        .append_feedback(event("u1", "e1", 10))
        .await
        .unwrap();
    let u = user("u1");
    let shown = s
        .store
        .user_model(&u)
        .await
        .unwrap()
        .expect("the user exists");
    assert_eq!(shown.feedback_events, 1);
    assert!(shown.pending_retrain);
    assert_eq!((shown.gate, shown.active, shown.latest), (None, None, None));
    assert!(shown.demonstrations.is_empty());
    let listed = s.store.users(None, &UserPrefix::any(), 10).await.unwrap();
    assert_eq!(listed.len(), 1);
    assert_eq!(listed[0].user_id, u);
    assert_eq!(listed[0].feedback_events, 1);
    assert_eq!(
        (listed[0].gate.clone(), listed[0].active.clone()),
        (None, None)
    );
    assert_eq!(s.store.active_policy(&u).await.unwrap(), None);
    assert!(s.store.versions(&u, None, 10).await.unwrap().is_empty());
    assert!(s.store.user_model(&user("nobody")).await.unwrap().is_none());
}

/// The published personal models page by user id: users without one are skipped, each
/// page starts after the last user of the one before, at most `limit` long, with each
/// user's active version.
async fn published_policies_page_by_user_id(s: Subject) {
    for u in ["u5", "u3", "u1", "u4", "u2"] {
        s.store.append_feedback(event(u, "e1", 10)).await.unwrap();
    }
    for (u, verdict, w) in [
        ("u1", Verdict::Passed, 0.125),
        ("u2", Verdict::Passed, 0.25),
        ("u3", Verdict::Gated, 0.375),
        ("u4", Verdict::Passed, 0.5),
        ("u4", Verdict::Passed, 0.625),
        ("u5", Verdict::Passed, 0.75),
    ] {
        let run = gate_run(job_for(&*s.store, u).await, verdict, Some(w));
        s.store.record_gate(run).await.unwrap();
        s.store
            .append_feedback(event(u, &format!("after{w}"), 20))
            .await
            .unwrap();
    }
    let page = |after: Option<&str>, limit| {
        let store = s.store.clone();
        let after = after.map(user);
        async move {
            let page = store.active_policies(after.as_ref(), limit).await.unwrap();
            page.into_iter()
                .map(|(u, p)| (u.to_string(), p))
                .collect::<Vec<_>>()
        }
    };
    let entry = |u: &str, version, w| (u.to_string(), served(version, w));
    assert_eq!(
        page(None, 2).await,
        [entry("u1", 1, 0.125), entry("u2", 1, 0.25)]
    );
    assert_eq!(
        page(Some("u2"), 2).await,
        [entry("u4", 2, 0.625), entry("u5", 1, 0.75)]
    );
    assert!(page(Some("u5"), 2).await.is_empty());
    assert_eq!(page(None, 10).await.len(), 4);
    assert_eq!(page(Some("u3"), 1).await, [entry("u4", 2, 0.625)]);
}

conformance!(
    a_passed_candidate_becomes_the_active_policy_and_is_reported,
    a_gated_candidate_is_recorded_as_a_version_but_not_published,
    a_gate_run_for_a_stale_incarnation_is_gone_and_writes_nothing,
    versions_page_newest_first_below_before,
    the_newest_fifty_versions_and_the_active_one_are_kept,
    a_user_without_a_gate_run_yet_is_listed_and_described,
    published_policies_page_by_user_id,
);

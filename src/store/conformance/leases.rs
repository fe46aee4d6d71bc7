//! [`Leases`](crate::store::Leases): claiming a user's retrain and the population model,
//! renewing, releasing, and the records fenced by the generation a claim took.

use std::time::Duration;

use super::fixtures::{event, gate_run, job_for, model, report, user};
use super::{Subject, conformance};
use crate::domain::timestamp::Timestamp;
use crate::learn::gate::Verdict;
use crate::store::leases::RetrainClaim;
use crate::store::models::GateRecorded;
use crate::store::population::PopulationRecord;

const LONG: Duration = Duration::from_secs(60);

/// One worker holds a user's retrain at a time: a second owner finds it held until the
/// lease's expiry, the holder may claim again (a new generation), a release frees it at
/// once, and a lease that ran out is anyone's.
async fn a_retrain_lease_has_one_holder_until_it_is_released_or_runs_out(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let job = job_for(&*s.store, "u").await;
    let before = Timestamp::unix_ms_now();
    let RetrainClaim::Claimed(a) = s.store.claim_retrain(&job, "a", LONG).await.unwrap() else {
        panic!("free at first")
    };
    match s.store.claim_retrain(&job, "b", LONG).await.unwrap() {
        RetrainClaim::Held { until_ms } => {
            let lease = LONG.as_millis() as i64;
            assert!((before + lease - 5_000..before + lease + 5_000).contains(&until_ms));
        }
        other => panic!("held by a: {other:?}"),
    }
    let RetrainClaim::Claimed(again) = s.store.claim_retrain(&job, "a", LONG).await.unwrap() else {
        panic!("the holder claims again")
    };
    assert!(again.generation > a.generation);
    assert!(
        !s.store.renew_retrain(&job, &a, LONG).await.unwrap(),
        "a's old generation"
    );
    assert!(s.store.renew_retrain(&job, &again, LONG).await.unwrap());
    s.store.release_retrain(&job, &again).await.unwrap();
    let RetrainClaim::Claimed(b) = s.store.claim_retrain(&job, "b", LONG).await.unwrap() else {
        panic!("free once released")
    };
    assert!(b.generation > again.generation);

    // A short lease runs out by itself.
    s.store.release_retrain(&job, &b).await.unwrap();
    let short = Duration::from_millis(300);
    assert!(matches!(
        s.store.claim_retrain(&job, "c", short).await.unwrap(),
        RetrainClaim::Claimed(_)
    ));
    assert!(matches!(
        s.store.claim_retrain(&job, "d", LONG).await.unwrap(),
        RetrainClaim::Held { .. }
    ));
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert!(matches!(
        s.store.claim_retrain(&job, "d", LONG).await.unwrap(),
        RetrainClaim::Claimed(_)
    ));
}

/// A gate run is recorded only under the lease generation it claimed: once another worker
/// claimed the user, the old holder's record writes nothing and publishes nothing; a claim
/// for events another worker's gate run covered finds them trained; an erased user is gone.
async fn a_record_under_a_lost_lease_writes_nothing(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let job = job_for(&*s.store, "u").await;
    let short = Duration::from_millis(200);
    let RetrainClaim::Claimed(stale) = s.store.claim_retrain(&job, "a", short).await.unwrap()
    else {
        panic!("free at first")
    };
    tokio::time::sleep(Duration::from_millis(400)).await;
    let RetrainClaim::Claimed(fresh) = s.store.claim_retrain(&job, "b", LONG).await.unwrap() else {
        panic!("a's lease ran out")
    };
    let mut late = gate_run(job.clone(), Verdict::Passed, Some(0.5));
    late.lease = Some(stale);
    assert_eq!(
        s.store.record_gate(late).await.unwrap(),
        GateRecorded::LeaseLost
    );
    let u = user("u");
    assert_eq!(s.store.active_policy(&u).await.unwrap(), None);
    assert!(s.store.versions(&u, None, 10).await.unwrap().is_empty());

    let mut current = gate_run(job.clone(), Verdict::Passed, Some(0.25));
    current.lease = Some(fresh.clone());
    assert!(matches!(
        s.store.record_gate(current).await.unwrap(),
        GateRecorded::Recorded {
            published: true,
            ..
        }
    ));
    s.store.release_retrain(&job, &fresh).await.unwrap();
    assert_eq!(
        s.store.claim_retrain(&job, "a", LONG).await.unwrap(),
        RetrainClaim::Trained,
        "b's gate run covered the job's events"
    );
    assert!(s.store.erase_user(&u).await.unwrap());
    assert_eq!(
        s.store.claim_retrain(&job, "a", LONG).await.unwrap(),
        RetrainClaim::Gone
    );
}

/// A run whose user was erased while it trained is `Gone`, though the erasure took its lease
/// with the user: the worker then counts the user gone, rather than waiting for the lease to
/// run out as if another worker had the user.
async fn a_leased_run_overtaken_by_an_erasure_is_gone(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let job = job_for(&*s.store, "u").await;
    let RetrainClaim::Claimed(lease) = s.store.claim_retrain(&job, "a", LONG).await.unwrap() else {
        panic!("free at first")
    };
    assert!(s.store.erase_user(&user("u")).await.unwrap());
    let mut run = gate_run(job, Verdict::Passed, Some(0.5));
    run.lease = Some(lease);
    assert_eq!(s.store.record_gate(run).await.unwrap(), GateRecorded::Gone);
    assert_eq!(s.store.active_policy(&user("u")).await.unwrap(), None);
}

fn population(at: i64) -> PopulationRecord {
    PopulationRecord {
        contributors: vec![user("a"), user("b")],
        fingerprint: vec![at as u8],
        feedback_events: 40,
        verdict: Verdict::Passed,
        reasons: vec!["passed".into()],
        policy: model(0.5),
        report: report(0.75),
        trained_at: Timestamp::from_unix_ms(5_000 + at),
        lease: None,
    }
}

/// The population model is trained by one worker at a time, and a candidate trained under
/// a lease another worker has since claimed is not recorded.
async fn the_population_lease_has_one_holder_and_fences_its_record(s: Subject) {
    let short = Duration::from_millis(200);
    let a = s
        .store
        .claim_population("a", short)
        .await
        .unwrap()
        .expect("free");
    assert_eq!(s.store.claim_population("b", LONG).await.unwrap(), None);
    assert!(s.store.renew_population(&a, short).await.unwrap());
    tokio::time::sleep(Duration::from_millis(400)).await;
    let b = s
        .store
        .claim_population("b", LONG)
        .await
        .unwrap()
        .expect("a's ran out");
    assert!(b.generation > a.generation);
    assert!(!s.store.renew_population(&a, LONG).await.unwrap());
    let stale = PopulationRecord {
        lease: Some(a),
        ..population(1)
    };
    assert_eq!(s.store.record_population(stale).await.unwrap(), None);
    assert_eq!(s.store.published_population().await.unwrap(), None);
    let current = PopulationRecord {
        lease: Some(b.clone()),
        ..population(2)
    };
    assert!(s.store.record_population(current).await.unwrap().is_some());
    s.store.release_population(&b).await.unwrap();
    assert!(s.store.claim_population("c", LONG).await.unwrap().is_some());
}

conformance!(
    a_retrain_lease_has_one_holder_until_it_is_released_or_runs_out,
    a_record_under_a_lost_lease_writes_nothing,
    a_leased_run_overtaken_by_an_erasure_is_gone,
    the_population_lease_has_one_holder_and_fences_its_record,
);

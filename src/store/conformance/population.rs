//! [`PopulationModels`](crate::store::PopulationModels): who contributes to the pool, the
//! sample drawn from it, and the population candidates recorded and published.

use futures_util::future::join_all;

use super::fixtures::{changes, event, gate_run, job, job_for, model, report, untrained, user};
use super::{Subject, conformance};
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::gate::Verdict;
use crate::store::Change;
use crate::store::models::{GateRecord, ServedPolicy};
use crate::store::population::{PopulationInput, PopulationRecord, PopulationVersion};

/// The population inputs, sorted by user.
async fn inputs(s: &Subject) -> Vec<(String, i64)> {
    let mut inputs: Vec<(String, i64)> = s
        .store
        .population_inputs()
        .await
        .unwrap()
        .into_iter()
        .map(|i| (i.user_id.to_string(), i.covered_seq))
        .collect();
    inputs.sort();
    inputs
}

/// The pool is the users whose latest gate run passed steps 1–2, each with the seq that run
/// covered: a collecting run, or a later run that does not contribute, leaves a user out,
/// and so does an erasure.
async fn population_inputs_are_the_users_whose_latest_gate_run_contributes(s: Subject) {
    assert!(inputs(&s).await.is_empty());
    for u in ["a", "b", "c", "d"] {
        for (id, ms) in [("e1", 10), ("e2", 20)] {
            s.store.append_feedback(event(u, id, ms)).await.unwrap();
        }
    }
    let a = job_for(&*s.store, "a").await;
    let d = job_for(&*s.store, "d").await;
    let d_first = job(
        "d",
        d.incarnation,
        super::fixtures::seqs(&*s.store, "d").await[0],
    );
    let c = job_for(&*s.store, "c").await;
    let runs = [
        gate_run(a.clone(), Verdict::Passed, Some(0.5)),
        gate_run(job_for(&*s.store, "b").await, Verdict::Collecting, None),
        gate_run(c.clone(), Verdict::Gated, Some(0.25)),
        GateRecord {
            contributes: false,
            ..gate_run(c, Verdict::Gated, None)
        },
        gate_run(d_first.clone(), Verdict::Gated, Some(0.25)),
    ];
    for run in runs {
        s.store.record_gate(run).await.unwrap();
    }
    let expected = vec![
        ("a".to_string(), a.covered_seq),
        ("d".to_string(), d_first.covered_seq),
    ];
    assert_eq!(inputs(&s).await, expected);
    assert!(s.store.erase_user(&user("a")).await.unwrap());
    assert_eq!(inputs(&s).await, expected[1..]);
}

/// The sample is at most `max` events of the inputs' covered feedback, in stored order, the
/// same on every read (another store's included) for the same seed and not for another,
/// drawn from every input, and all of the pool, as stored, when the pool is small enough.
async fn the_sample_is_bounded_stable_ordered_and_covers_only_the_inputs(s: Subject) {
    let sent: Vec<_> = (0..300)
        .map(|i| event(["a", "b", "c"][i % 3], &format!("e{i}"), i as i64))
        .collect();
    for answer in join_all(sent.iter().map(|f| s.store.append_feedback(f.clone()))).await {
        answer.unwrap();
    }
    let log = untrained(&*s.store).await;
    assert_eq!(log.len(), 300);
    // a and b contribute, a only through the 150th event of the log; c does not.
    let (a_through, b_through) = (log[149].seq, log[299].seq);
    let inputs = [
        PopulationInput {
            user_id: user("a"),
            covered_seq: a_through,
        },
        PopulationInput {
            user_id: user("b"),
            covered_seq: b_through,
        },
    ];
    let pool: Vec<(String, Feedback)> = log
        .iter()
        .filter(|e| match e.user_id.as_str() {
            "a" => e.seq <= a_through,
            "b" => e.seq <= b_through,
            _ => false,
        })
        .map(|e| {
            let f = &sent[usize::try_from(e.received_ms - 5).unwrap()];
            let feedback = Feedback {
                context: f.context,
                action: f.action,
                reward: f.reward,
                propensity: None,
            };
            (format!("{}/{}", f.user_id, f.event_id), feedback)
        })
        .collect();
    assert!(pool.len() > 100 && pool.len() < 200, "{}", pool.len());

    let all = s.store.sampled_feedback(&inputs, 1_000, 7).await.unwrap();
    assert_eq!(all, pool);
    let sample = s.store.sampled_feedback(&inputs, 40, 7).await.unwrap();
    assert_eq!(sample.len(), 40);
    assert_eq!(
        sample,
        s.store.sampled_feedback(&inputs, 40, 7).await.unwrap()
    );
    let other = s.reopen().await;
    assert_eq!(
        sample,
        other.sampled_feedback(&inputs, 40, 7).await.unwrap()
    );
    assert_ne!(
        sample,
        s.store.sampled_feedback(&inputs, 40, 8).await.unwrap()
    );
    let order: Vec<usize> = sample
        .iter()
        .map(|drawn| {
            pool.iter()
                .position(|p| p == drawn)
                .expect("drawn from the pool")
        })
        .collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]), "in stored order");
    let from_a = sample.iter().filter(|(id, _)| id.starts_with("a/")).count();
    assert!(
        from_a > 0 && from_a < 40,
        "both users are drawn from: {from_a} of a"
    );
    assert!(
        s.store
            .sampled_feedback(&[], 40, 7)
            .await
            .unwrap()
            .is_empty()
    );
}

/// A population candidate of parameters `w`.
fn candidate(verdict: Verdict, w: f64, at: i64) -> PopulationRecord {
    PopulationRecord {
        contributors: vec![user("a"), user("b")],
        fingerprint: vec![1, 2, 3, at as u8],
        feedback_events: 40 + at,
        verdict,
        reasons: vec![format!("{verdict:?}")],
        policy: model(w),
        report: report(0.75),
        trained_at: Timestamp::from_unix_ms(5_000 + at),
        lease: None,
    }
}

/// How `record` is stored as `version`.
fn stored(record: &PopulationRecord, version: i64) -> PopulationVersion {
    PopulationVersion {
        version,
        published: record.verdict == Verdict::Passed,
        contributors: record.contributors.iter().map(|u| u.to_string()).collect(),
        fingerprint: record.fingerprint.clone(),
        feedback_events: record.feedback_events,
        verdict: record.verdict,
        reasons: record.reasons.clone(),
        policy: record.policy.clone(),
        report: record.report.clone(),
        trained_at: record.trained_at,
    }
}

/// The population versions reported published, in order.
fn reported(s: &Subject) -> Vec<ServedPolicy> {
    changes(s)
        .into_iter()
        .filter_map(|c| match c {
            Change::PopulationPublished(p) => Some(p),
            _ => None,
        })
        .collect()
}

/// Before any candidate there is no population model; a passed candidate is stored as it
/// was recorded, published, served (to another store on the database too) and reported as
/// `Change::PopulationPublished`.
async fn a_passed_population_candidate_is_published_and_reported(s: Subject) {
    let empty = s.store.population_model().await.unwrap();
    assert_eq!((empty.latest, empty.active), (None, None));
    assert_eq!(s.store.published_population().await.unwrap(), None);
    let record = candidate(Verdict::Passed, 0.25, 1);
    let version = s
        .store
        .record_population(record.clone())
        .await
        .unwrap()
        .unwrap();
    let served = ServedPolicy {
        version,
        policy: model(0.25),
    };
    assert_eq!(
        s.store.published_population().await.unwrap(),
        Some(served.clone())
    );
    assert_eq!(reported(&s), std::slice::from_ref(&served));
    let row = s.store.population_model().await.unwrap();
    assert_eq!(row.latest, Some(stored(&record, version)));
    assert_eq!(row.active, Some(stored(&record, version)));
    let other = s.reopen().await;
    assert_eq!(other.published_population().await.unwrap(), Some(served));
}

/// A gated candidate is the latest but is neither served nor reported; the published one
/// stays until a later candidate passes, which is then served and reported after the first.
async fn a_gated_population_candidate_is_recorded_but_not_served(s: Subject) {
    let first = s
        .store
        .record_population(candidate(Verdict::Passed, 0.25, 1))
        .await
        .unwrap()
        .unwrap();
    let gated = candidate(Verdict::Gated, 0.5, 2);
    let second = s
        .store
        .record_population(gated.clone())
        .await
        .unwrap()
        .unwrap();
    assert!(second > first, "{second} after {first}");
    let row = s.store.population_model().await.unwrap();
    assert_eq!(row.latest, Some(stored(&gated, second)));
    assert_eq!(row.active.map(|v| v.version), Some(first));
    let published = s.store.published_population().await.unwrap();
    assert_eq!(published.map(|p| p.version), Some(first));
    assert_eq!(reported(&s).len(), 1);

    let passed = candidate(Verdict::Passed, 0.75, 3);
    let third = s
        .store
        .record_population(passed.clone())
        .await
        .unwrap()
        .unwrap();
    assert!(third > second);
    let row = s.store.population_model().await.unwrap();
    assert_eq!(row.latest, Some(stored(&passed, third)));
    assert_eq!(row.active, row.latest, "the latest is the published one");
    let versions: Vec<i64> = reported(&s).iter().map(|p| p.version).collect();
    assert_eq!(versions, [first, third]);
    let served = s.store.published_population().await.unwrap().unwrap();
    assert_eq!((served.version, served.policy), (third, model(0.75)));
}

/// The published population model is kept however many candidates follow it.
async fn the_published_population_model_is_kept_however_many_candidates_follow(s: Subject) {
    let record = candidate(Verdict::Passed, 0.25, 1);
    let first = s
        .store
        .record_population(record.clone())
        .await
        .unwrap()
        .unwrap();
    let mut last = first;
    for i in 0..55 {
        let next = s
            .store
            .record_population(candidate(Verdict::Gated, 0.5, 2 + i))
            .await;
        last = next.unwrap().unwrap();
    }
    let row = s.store.population_model().await.unwrap();
    assert_eq!(row.active, Some(stored(&record, first)));
    assert_eq!(row.latest.map(|v| v.version), Some(last));
    let served = s.store.published_population().await.unwrap();
    assert_eq!(served.map(|p| p.version), Some(first));
}

conformance!(
    population_inputs_are_the_users_whose_latest_gate_run_contributes,
    the_sample_is_bounded_stable_ordered_and_covers_only_the_inputs,
    a_passed_population_candidate_is_published_and_reported,
    a_gated_population_candidate_is_recorded_but_not_served,
    the_published_population_model_is_kept_however_many_candidates_follow,
);

//! What the dashboard reads: each user's gate history, the fleet's aggregates, the user list
//! by id prefix, and a user's latest feedback.

use super::fixtures::{event, gate_run, job_for, model, report, user};
use super::{Subject, conformance};
use crate::domain::ids::EventId;
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::answer_bias::AnswerCheck;
use crate::learn::consistency::Consistency;
use crate::learn::gate::{GateOutcome, GateSettings, check_promotion, evaluate};
use crate::learn::gate::{GateStep, Verdict};
use crate::learn::learner::Fitted;
use crate::learn::off_policy::{Estimate, OffPolicyReport};
use crate::learn::trainer::{TrainError, TrainingReport};
use crate::store::fleet::{FleetSummary, bin_of};
use crate::store::models::{GateRecord, VERDICTS_KEPT};
use crate::store::users::{UserImport, UserPrefix};

/// Every gate run is kept, those that trained nothing too, numbered per user and read oldest
/// first; only the last [`VERDICTS_KEPT`] stay, and erasing the user deletes them.
async fn gate_runs_are_kept_per_user_up_to_the_last_hundred(s: Subject) {
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    s.store.append_feedback(event("v", "e1", 10)).await.unwrap();
    let job = job_for(&*s.store, "u").await;
    let runs = VERDICTS_KEPT + 2;
    for n in 0..runs {
        let run = match n % 3 {
            0 => gate_run(job.clone(), Verdict::Collecting, None),
            1 => gate_run(job.clone(), Verdict::Gated, Some(0.5)),
            _ => gate_run(job.clone(), Verdict::Passed, Some(0.875)),
        };
        let run = GateRecord {
            evaluated_at: Timestamp::from_unix_ms(1_000 + n),
            ..run
        };
        s.store.record_gate(run).await.unwrap();
    }
    let v = job_for(&*s.store, "v").await;
    s.store
        .record_gate(gate_run(v, Verdict::Gated, None))
        .await
        .unwrap();

    let history = s.store.gate_history(&user("u"), 500).await.unwrap();
    assert_eq!(history.len() as i64, VERDICTS_KEPT);
    let numbers: Vec<i64> = history.iter().map(|r| r.run).collect();
    assert_eq!(numbers, (3..=runs).collect::<Vec<_>>(), "oldest first");
    // Run 3 was the third recorded (n = 2): passed, with a published candidate.
    let first = &history[0];
    assert_eq!(first.evaluated_at, Timestamp::from_unix_ms(1_002));
    assert_eq!(
        (first.verdict, first.step),
        (Verdict::Passed, GateStep::Passed)
    );
    assert_eq!(
        (first.train_accuracy, first.validation_accuracy),
        (Some(0.875), Some(0.75))
    );
    assert!(first.published && first.version.is_some());
    assert_eq!(first.consistency_ratio, Some(0.875));
    assert!(first.span.is_some() && !first.reasons.is_empty());
    let collecting = &history[1];
    assert_eq!(
        (collecting.verdict, collecting.step),
        (Verdict::Collecting, GateStep::Data)
    );
    assert_eq!(
        (
            collecting.version,
            collecting.validation_accuracy,
            collecting.published
        ),
        (None, None, false)
    );
    let gated = &history[2];
    assert_eq!(gated.step, GateStep::Validation);
    assert!(gated.version.is_some() && !gated.published);

    let latest = s.store.gate_history(&user("u"), 2).await.unwrap();
    let numbers: Vec<i64> = latest.iter().map(|r| r.run).collect();
    assert_eq!(numbers, [runs - 1, runs], "the latest two, oldest first");
    let other = s.store.gate_history(&user("v"), 10).await.unwrap();
    assert_eq!(other.len(), 1);
    assert_eq!((other[0].run, other[0].step), (1, GateStep::Consistency));

    assert!(s.store.erase_user(&user("u")).await.unwrap());
    assert!(
        s.store
            .gate_history(&user("u"), 10)
            .await
            .unwrap()
            .is_empty()
    );
    assert_eq!(s.store.gate_history(&user("v"), 10).await.unwrap().len(), 1);
}

/// The fleet's figures count every user once by status, the latest verdicts by step, and
/// bin the latest consistency ratios and the published models' validation accuracies.
async fn the_fleet_is_counted_by_status_step_and_bins(s: Subject) {
    let empty = s.store.fleet_summary(10).await.unwrap();
    assert_eq!(
        empty,
        FleetSummary {
            consistency: vec![0; 10],
            accuracy: vec![0; 10],
            ..FleetSummary::default()
        }
    );
    for u in ["a", "b", "c", "d"] {
        s.store.append_feedback(event(u, "e1", 10)).await.unwrap();
    }
    let run = |u: &'static str, verdict, candidate| {
        let store = s.store.clone();
        async move {
            let job = job_for(&*store, u).await;
            store
                .record_gate(gate_run(job, verdict, candidate))
                .await
                .unwrap();
        }
    };
    run("a", Verdict::Passed, Some(0.875)).await;
    run("b", Verdict::Gated, Some(0.5)).await;
    run("c", Verdict::Collecting, None).await;
    // A later gated run keeps a's published model, and its accuracy, counted.
    s.store.append_feedback(event("a", "e2", 11)).await.unwrap();
    run("a", Verdict::Gated, None).await;
    s.store
        .import_user(UserImport {
            user_id: user("i"),
            feedback: vec![(
                EventId::parse("x1").unwrap(),
                Feedback {
                    context: event("i", "x1", 1).context,
                    action: event("i", "x1", 1).action,
                    reward: event("i", "x1", 1).reward,
                    propensity: None,
                },
            )],
            model: Some((model(0.5), report(0.5))),
            at: Timestamp::from_unix_ms(5),
        })
        .await
        .unwrap();

    let fleet = s.store.fleet_summary(20).await.unwrap();
    // d has feedback and no gate run: collecting; b gated; a and i active.
    assert_eq!(fleet.by_status, [2, 1, 2]);
    assert_eq!(
        fleet.by_step,
        [
            (Verdict::Collecting, GateStep::Data, 1),
            (Verdict::Gated, GateStep::Consistency, 1),
            (Verdict::Gated, GateStep::Validation, 1),
            (Verdict::Passed, GateStep::Passed, 1),
        ]
    );
    let mut consistency = vec![0; 20];
    consistency[bin_of(0.875, 20)] = 3;
    assert_eq!(fleet.consistency, consistency, "a, b, c; i has no ratio");
    let mut accuracy = vec![0; 20];
    accuracy[bin_of(0.75, 20)] += 1;
    accuracy[bin_of(0.375, 20)] += 1;
    assert_eq!(fleet.accuracy, accuracy, "a's published 0.75 and i's 0.375");
}

/// A prefix narrows the list to the ids that start with it, in the same order and pages.
async fn users_are_listed_by_id_prefix(s: Subject) {
    for u in ["ab", "b", "abd", "a", "abc", "ac", "ab-1"] {
        s.store.append_feedback(event(u, "e1", 10)).await.unwrap();
    }
    let list = |after: Option<&str>, prefix: &str, limit: u32| {
        let store = s.store.clone();
        let (after, prefix) = (after.map(user), UserPrefix::parse(prefix).unwrap());
        async move {
            let rows = store.users(after.as_ref(), &prefix, limit).await.unwrap();
            rows.iter()
                .map(|r| r.user_id.to_string())
                .collect::<Vec<_>>()
        }
    };
    assert_eq!(list(None, "ab", 10).await, ["ab", "ab-1", "abc", "abd"]);
    assert_eq!(list(None, "ab", 2).await, ["ab", "ab-1"]);
    assert_eq!(list(Some("ab-1"), "ab", 10).await, ["abc", "abd"]);
    assert_eq!(list(None, "abd", 10).await, ["abd"]);
    assert!(list(None, "abz", 10).await.is_empty());
    assert!(list(None, "A", 10).await.is_empty(), "ids compare by byte");
    assert_eq!(list(None, "", 10).await.len(), 7);
}

/// A user's latest feedback, newest first, bounded.
async fn a_users_recent_feedback_is_newest_first(s: Subject) {
    for (n, id) in ["e1", "e2", "e3"].iter().enumerate() {
        s.store
            .append_feedback(event("u", id, 10 + n as i64))
            .await
            .unwrap();
    }
    s.store.append_feedback(event("v", "e9", 10)).await.unwrap();
    let recent = s.store.recent_feedback(&user("u"), 2).await.unwrap();
    let ids: Vec<&str> = recent.iter().map(|f| f.event_id.as_str()).collect();
    assert_eq!(ids, ["e3", "e2"]);
    assert_eq!(recent[0].context, event("u", "e3", 12).context);
    assert!(
        s.store
            .recent_feedback(&user("w"), 5)
            .await
            .unwrap()
            .is_empty()
    );
}

/// The gate's own outcome settled at `step`, with the reasons it writes.
fn outcome(step: GateStep) -> GateOutcome {
    let settings = GateSettings::default();
    let fitted = |validation: f64| {
        Ok(Fitted {
            model: model(0.5),
            report: TrainingReport {
                validation_accuracy: validation,
                ..report(0.875)
            },
        })
    };
    let consistent = Consistency {
        pairs: 12,
        consistent_pairs: 12,
    };
    let context = event("u", "e", 1).context;
    let biased: Vec<Feedback> = (0..60)
        .map(|_| Feedback {
            context,
            action: crate::domain::action::Action::LaneChange,
            reward: crate::domain::action::Reward::Agree,
            propensity: Some(0.5),
        })
        .collect();
    let answers = |biased_answers: bool| {
        if biased_answers {
            AnswerCheck::of(&biased)
        } else {
            AnswerCheck::default()
        }
    };
    let run = |events, counts, biased_answers, trained| {
        evaluate(events, counts, answers(biased_answers), &settings, || {
            trained
        })
    };
    match step {
        GateStep::Data => run(5, consistent, false, fitted(0.9)),
        GateStep::Consistency => run(
            40,
            Consistency {
                pairs: 12,
                consistent_pairs: 3,
            },
            false,
            fitted(0.9),
        ),
        GateStep::Answers => run(60, consistent, true, fitted(0.9)),
        GateStep::Training => run(40, consistent, false, Err(TrainError::NoCandidate)),
        GateStep::Validation => run(40, consistent, false, fitted(0.5)),
        GateStep::Passed => run(40, consistent, false, fitted(0.9)),
        GateStep::Promotion => {
            let estimate = |snips: f64| Estimate {
                events: 60,
                ips: snips,
                snips,
                snips_low: snips - 0.05,
                snips_high: snips + 0.05,
            };
            let mut passed = run(40, consistent, false, fitted(0.9));
            if let Some(c) = &mut passed.candidate {
                c.report.off_policy = Some(OffPolicyReport {
                    chosen: Some(estimate(0.2)),
                    uniform: None,
                    active: Some(estimate(0.9)),
                });
            }
            check_promotion(&mut passed, &settings, true);
            passed
        }
    }
}

/// Migration 0009 fills in the step of every latest verdict recorded before it from the
/// reasons, as the gate would have recorded it, and the published accuracy from the report.
async fn the_dashboard_migration_fills_in_the_steps_and_accuracies_of_earlier_runs(s: Subject) {
    for (k, step) in GateStep::ALL.iter().enumerate() {
        let name = format!("u{k}");
        s.store
            .append_feedback(event(&name, "e1", 10))
            .await
            .unwrap();
        let gate = outcome(*step);
        assert_eq!(gate.step, *step, "the fixture's outcome");
        let record = GateRecord {
            verdict: gate.verdict,
            step: gate.step,
            reasons: gate.reasons,
            candidate: gate.candidate.map(|c| (c.model, c.report)),
            ..gate_run(job_for(&*s.store, &name).await, gate.verdict, None)
        };
        s.store.record_gate(record).await.unwrap();
    }
    let recorded = s.store.fleet_summary(20).await.unwrap();
    assert_eq!(recorded.by_step.len(), GateStep::ALL.len(), "{recorded:?}");
    s.execute(
        "DROP TABLE gate_verdicts;
         ALTER TABLE user_state DROP COLUMN step;
         ALTER TABLE user_state DROP COLUMN active_accuracy;
         DELETE FROM _sqlx_migrations WHERE version = 9;",
    )
    .await;
    let migrated = s.reopen().await;
    assert_eq!(migrated.fleet_summary(20).await.unwrap(), recorded);
}

conformance!(
    the_dashboard_migration_fills_in_the_steps_and_accuracies_of_earlier_runs,
    gate_runs_are_kept_per_user_up_to_the_last_hundred,
    the_fleet_is_counted_by_status_step_and_bins,
    users_are_listed_by_id_prefix,
    a_users_recent_feedback_is_newest_first,
);

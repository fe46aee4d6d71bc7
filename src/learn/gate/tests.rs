use super::*;
use crate::learn::model::Model;
use crate::learn::network::Policy;
use crate::learn::trainer::{StopReason, TrainingReport};
use std::cell::Cell;

fn candidate(validation_accuracy: f64) -> Result<Fitted, TrainError> {
    Ok(Fitted {
        model: Model::paper(Policy::from_slice(&[0.0; Policy::PARAMS]).unwrap()),
        report: TrainingReport {
            steps: 1000,
            stop_reason: StopReason::Converged,
            curve: Vec::new(),
            train_accuracy: validation_accuracy,
            validation_accuracy,
            objective: 1.0,
            learner: LearnerName::Paper,
            selection: SelectionMethod::Split,
            candidates: Vec::new(),
            prior: None,
            span: None,
            off_policy: None,
        },
    })
}

fn counts(pairs: u64, consistent_pairs: u64) -> Consistency {
    Consistency {
        pairs,
        consistent_pairs,
    }
}

#[test]
fn too_few_events_or_pairs_is_collecting_and_trains_nothing() {
    let trained = Cell::new(false);
    let s = GateSettings::default();
    let o = evaluate(19, counts(50, 50), AnswerCheck::default(), &s, || {
        trained.set(true);
        candidate(1.0)
    });
    assert_eq!(o.verdict, Verdict::Collecting);
    let o2 = evaluate(100, counts(9, 9), AnswerCheck::default(), &s, || {
        trained.set(true);
        candidate(1.0)
    });
    assert_eq!(o2.verdict, Verdict::Collecting);
    assert!(!trained.get());
    assert_eq!(o.reasons.len(), 1);
}

#[test]
fn inconsistent_feedback_is_gated_before_any_training() {
    let trained = Cell::new(false);
    let o = evaluate(
        180,
        counts(90, 40),
        AnswerCheck::default(),
        &GateSettings::default(),
        || {
            trained.set(true);
            candidate(1.0)
        },
    );
    assert_eq!(o.verdict, Verdict::Gated);
    assert!(!trained.get(), "the trainer ran for a gated user");
    assert!(o.candidate.is_none());
    assert!(
        o.reasons[1].contains("0.444 < min_consistency 0.6"),
        "{:?}",
        o.reasons
    );
}

#[test]
fn a_candidate_below_the_validation_floor_is_gated_but_kept_for_the_record() {
    let o = evaluate(
        180,
        counts(90, 80),
        AnswerCheck::default(),
        &GateSettings::default(),
        || candidate(0.69),
    );
    assert_eq!(o.verdict, Verdict::Gated);
    assert!(o.candidate.is_some());
    // Steps 1, 2 (consistency, then the answer-bias check skipped on no logged decision), 3.
    assert_eq!(o.reasons.len(), 4, "{:?}", o.reasons);
    assert!(o.reasons[2].contains("answer-bias check skipped"));
    let o = evaluate(
        180,
        counts(90, 80),
        AnswerCheck::default(),
        &GateSettings::default(),
        || candidate(0.7),
    );
    assert_eq!(o.verdict, Verdict::Passed);
}

#[test]
fn a_training_error_is_a_gated_verdict_with_its_reason() {
    let o = evaluate(
        180,
        counts(90, 80),
        AnswerCheck::default(),
        &GateSettings::default(),
        || Err(TrainError::EmptyValidationSet),
    );
    assert_eq!(o.verdict, Verdict::Gated);
    assert!(o.reasons[3].contains("validation set is empty"));
}

#[test]
fn answer_bias_gates_before_training_and_can_be_switched_off() {
    let biased = AnswerCheck {
        logged: 200,
        randomized: 200,
        yes_sum: 1.5,
        standard_error: 0.1,
    };
    let o = evaluate(
        200,
        counts(90, 80),
        biased,
        &GateSettings::default(),
        || panic!("trained a user whose answers do not follow the action"),
    );
    assert_eq!((o.verdict, o.consistent), (Verdict::Gated, false));
    assert!(o.reasons[2].contains("answer bias"), "{:?}", o.reasons);
    let off = GateSettings {
        answer_bias_check: false,
        ..GateSettings::default()
    };
    let o = evaluate(200, counts(90, 80), biased, &off, || candidate(0.9));
    assert_eq!((o.verdict, o.reasons.len()), (Verdict::Passed, 3));
}

fn estimate(events: u32, snips: f64, half_width: f64) -> crate::learn::off_policy::Estimate {
    crate::learn::off_policy::Estimate {
        events,
        ips: snips,
        snips,
        snips_low: snips - half_width,
        snips_high: snips + half_width,
    }
}

/// A passed outcome whose candidate's off-policy report holds `chosen` and `active`.
fn passed_with(
    chosen: crate::learn::off_policy::Estimate,
    active: Option<crate::learn::off_policy::Estimate>,
) -> GateOutcome {
    let mut outcome = evaluate(
        40,
        counts(12, 12),
        AnswerCheck::default(),
        &GateSettings::default(),
        || candidate(0.9),
    );
    assert_eq!(outcome.verdict, Verdict::Passed);
    if let Some(c) = &mut outcome.candidate {
        c.report.off_policy = Some(crate::learn::off_policy::OffPolicyReport {
            chosen: Some(chosen),
            uniform: None,
            active,
        });
    }
    outcome
}

#[test]
fn step_4_keeps_back_a_candidate_whose_interval_lies_below_the_published_model() {
    let settings = GateSettings::default();
    let mut below = passed_with(estimate(60, 0.6, 0.1), Some(estimate(60, 0.8, 0.05)));
    check_promotion(&mut below, &settings, true);
    assert_eq!(below.verdict, Verdict::Gated);
    assert!(
        below.reasons.last().unwrap().contains("lies below"),
        "{:?}",
        below.reasons
    );
    assert!(below.candidate.is_some(), "recorded, not published");

    let mut reaches = passed_with(estimate(60, 0.72, 0.1), Some(estimate(60, 0.8, 0.05)));
    check_promotion(&mut reaches, &settings, true);
    assert_eq!(reaches.verdict, Verdict::Passed);
    assert!(
        reaches.reasons.last().unwrap().contains("reaches"),
        "{:?}",
        reaches.reasons
    );

    let mut few = passed_with(estimate(30, 0.2, 0.1), Some(estimate(30, 0.8, 0.05)));
    check_promotion(&mut few, &settings, true);
    assert_eq!(few.verdict, Verdict::Passed);
    assert!(
        few.reasons.last().unwrap().contains("30 logged decisions"),
        "{:?}",
        few.reasons
    );

    // The published model's estimate counts only decisions it was not trained on.
    let mut unseen = passed_with(estimate(60, 0.2, 0.1), Some(estimate(12, 0.9, 0.1)));
    check_promotion(&mut unseen, &settings, true);
    assert_eq!(unseen.verdict, Verdict::Passed);
    assert!(
        unseen
            .reasons
            .last()
            .unwrap()
            .contains("12 logged decisions it was not trained on"),
        "{:?}",
        unseen.reasons
    );
    let mut none_unseen = passed_with(estimate(60, 0.2, 0.1), None);
    check_promotion(&mut none_unseen, &settings, true);
    assert_eq!(none_unseen.verdict, Verdict::Passed);
    assert!(
        none_unseen
            .reasons
            .last()
            .unwrap()
            .contains("0 logged decisions it was not"),
        "{:?}",
        none_unseen.reasons
    );

    let mut first = passed_with(estimate(60, 0.2, 0.1), None);
    check_promotion(&mut first, &settings, false);
    assert_eq!(first.verdict, Verdict::Passed);
    assert!(
        first.reasons.last().unwrap().contains("no published model"),
        "{:?}",
        first.reasons
    );

    let off = GateSettings {
        promotion_check: false,
        ..settings
    };
    let mut unchecked = passed_with(estimate(60, 0.6, 0.1), Some(estimate(60, 0.8, 0.05)));
    let before = unchecked.reasons.len();
    check_promotion(&mut unchecked, &off, true);
    assert_eq!(
        (unchecked.verdict, unchecked.reasons.len()),
        (Verdict::Passed, before)
    );
}

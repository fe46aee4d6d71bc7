use super::*;
use crate::domain::action::Reward;
use crate::domain::context::paper_grid;
use crate::learn::hyperparams::{Hyperparams, Regularization};
use crate::learn::split::split_feedback;
use crate::sim::subjects::{PANEL, run_protocol};

fn hp() -> ValidHyperparams {
    Hyperparams::default().validate().unwrap()
}

/// Both actions in every grid context, answered by a noiseless rule: lane change when the
/// rear gap is at least 30 m.
fn noiseless() -> Vec<(String, Feedback)> {
    paper_grid()
        .into_iter()
        .flat_map(|context| {
            Action::ALL.map(|action| {
                let wanted = if context.values()[1] >= 30.0 {
                    Action::LaneChange
                } else {
                    Action::LaneKeep
                };
                let reward = if action == wanted {
                    Reward::Agree
                } else {
                    Reward::Disagree
                };
                Feedback {
                    context,
                    action,
                    reward,
                    propensity: None,
                }
            })
        })
        .enumerate()
        .map(|(i, f)| (format!("e{i}"), f))
        .collect()
}

#[test]
fn learns_a_noiseless_rule_and_stops_by_the_stop_rule() {
    let (training, validation) = split_feedback(&noiseless(), 0.2);
    let trained = train(&training, &validation, &hp(), 1).unwrap();
    let r = &trained.report;
    assert_eq!(r.stop_reason, StopReason::Converged);
    assert!(
        r.steps >= 1000,
        "stopped before the window filled: {}",
        r.steps
    );
    assert!(r.validation_accuracy >= 0.95, "{r:?}");
    assert!(r.train_accuracy >= 0.95, "{r:?}");
}

#[test]
fn the_same_inputs_and_seed_give_the_same_model_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let session = run_protocol(&PANEL[0], &mut rng);
    let (training, validation) = split_feedback(&session.feedback, 0.2);
    let a = train(&training, &validation, &hp(), 42).unwrap();
    let b = train(&training, &validation, &hp(), 42).unwrap();
    let bits = |t: &Trained| {
        t.policy
            .to_vec()
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.report, b.report);
    let c = train(&training, &validation, &hp(), 43).unwrap();
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn the_curve_has_at_most_the_limit_of_evenly_spaced_points_ending_at_the_last_step() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let session = run_protocol(&PANEL[3], &mut rng); // inconsistent: runs to the cap
    let (training, validation) = split_feedback(&session.feedback, 0.2);
    let capped = Hyperparams {
        step_cap: 4321,
        ..Hyperparams::default()
    }
    .validate()
    .unwrap();
    let r = train(&training, &validation, &capped, 0).unwrap().report;
    assert_eq!(r.stop_reason, StopReason::StepCap);
    assert_eq!(r.steps, 4321);
    assert!(
        r.curve.len() <= 100 && r.curve.len() >= 50,
        "{}",
        r.curve.len()
    );
    assert_eq!(r.curve.last().map(|p| p.step), Some(4321));
    assert!(r.curve.windows(2).all(|w| w[0].step < w[1].step));
    assert!(
        r.curve
            .iter()
            .all(|p| (0.0..=1.0).contains(&p.train_accuracy))
    );
}

#[test]
fn the_stop_rule_needs_the_accuracy_floor_as_well_as_stability() {
    let (training, validation) = split_feedback(&noiseless(), 0.2);
    let unreachable = Hyperparams {
        stop_min_validation_accuracy: 1.0,
        step_cap: 3000,
        ..Hyperparams::default()
    };
    let r = train(&training, &validation, &unreachable.validate().unwrap(), 1);
    let r = r.unwrap().report;
    // Accuracy 1.0 on validation may be reached; if so, it converged. If not, it capped.
    if r.validation_accuracy < 1.0 {
        assert_eq!(r.stop_reason, StopReason::StepCap);
        assert_eq!(r.steps, 3000);
    } else {
        assert_eq!(r.stop_reason, StopReason::Converged);
    }
}

#[test]
fn reading_rho_as_an_l2_penalty_of_one_crushes_the_model_to_one_action() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let session = run_protocol(&PANEL[0], &mut rng);
    let (training, validation) = split_feedback(&session.feedback, 0.2);
    let constant = train(&training, &validation, &hp(), 7).unwrap();
    let l2 = Hyperparams {
        regularization: Regularization::L2(1.0),
        ..Hyperparams::default()
    };
    let crushed = train(&training, &validation, &l2.validate().unwrap(), 7).unwrap();
    let decisions: std::collections::HashSet<Action> = paper_grid()
        .iter()
        .map(|c| crushed.policy.decide(c))
        .collect();
    assert_eq!(decisions.len(), 1, "L2(1) still separates the grid");
    assert!(
        constant.report.validation_accuracy > crushed.report.validation_accuracy + 0.1,
        "constant {} vs L2 {}",
        constant.report.validation_accuracy,
        crushed.report.validation_accuracy
    );
}

#[test]
fn empty_sets_and_bad_settings_are_refused() {
    let (training, validation) = split_feedback(&noiseless(), 0.2);
    assert_eq!(
        train(&[], &validation, &hp(), 0).unwrap_err(),
        TrainError::EmptyTrainingSet
    );
    assert_eq!(
        train(&training, &[], &hp(), 0).unwrap_err(),
        TrainError::EmptyValidationSet
    );
    let bad = Hyperparams {
        learning_rate: f64::NAN,
        ..Hyperparams::default()
    }
    .validate();
    assert_eq!(bad.unwrap_err().name, "learning_rate");
    let bad = Hyperparams {
        batch_size: 0,
        ..Hyperparams::default()
    }
    .validate();
    assert_eq!(bad.unwrap_err().name, "batch_size");
    let bad = Hyperparams {
        regularization: Regularization::L2(10.0),
        ..Hyperparams::default()
    };
    assert_eq!(bad.validate().unwrap_err().name, "regularization");
}

#[test]
fn the_window_standard_deviation_is_exact() {
    let mut w = Window::new(4);
    for c in [3, 3, 3, 3] {
        w.push(c);
    }
    assert_eq!(w.sd(4), 0.0);
    w.push(1); // window now 3, 3, 3, 1 of 4: accuracies .75 ×3 and .25
    let expected = {
        let xs = [0.75f64, 0.75, 0.75, 0.25];
        let m = xs.iter().sum::<f64>() / 4.0;
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 4.0).sqrt()
    };
    assert!((w.sd(4) - expected).abs() < 1e-12);
}

use super::*;
use crate::learn::hyperparams::Hyperparams;
use crate::learn::learner::LearnerName;

/// The additive learner alone: the protocol's loop at a cost a debug build can run.
fn additive() -> SelectionSettings {
    SelectionSettings {
        learners: vec![LearnerName::Additive],
        ..crate::sim::fleet::defaults(Hyperparams::default().validate().unwrap())
    }
}

#[test]
fn epsilon_is_agreed_with_more_than_the_coin() {
    let report = run(
        3,
        80,
        &additive(),
        &[("uniform", 1.0), ("epsilon", 0.1)],
        Limits::default(),
    )
    .unwrap();
    let [uniform, epsilon] = [&report.strategies[0], &report.strategies[1]];
    assert!((uniform.agreement - 0.5).abs() < 0.06, "{uniform:?}");
    assert!(epsilon.agreement > uniform.agreement + 0.1, "{epsilon:?}");
    assert!(epsilon.final_accuracy > 0.7, "{epsilon:?}");
}

#[test]
fn a_user_run_repeats_bit_for_bit_and_users_are_of_every_kind() {
    let users = users();
    assert_eq!(users.len(), CONSISTENT + 2 * UNRELIABLE_EACH);
    let kinds: std::collections::HashSet<_> = users.iter().map(|(k, _)| *k).collect();
    assert_eq!(kinds.len(), 3);
    let settings = additive();
    let run = Loop {
        settings: &settings,
        decisions: DecisionSettings {
            exploration: Exploration::new("epsilon", 0.2, 8, 0.05).unwrap(),
            envelope: Envelope::OFF,
        },
        explore: true,
        limits: Limits::default(),
    };
    let (once, p1) = follow_all(&users[..4], 5, 60, &run);
    let (again, p2) = follow_all(&users[..4], 5, 60, &run);
    assert_eq!(p1.map(|p| p.model), p2.map(|p| p.model));
    for (once, again) in once.iter().zip(&again) {
        assert_eq!(once.agreed, again.agreed);
        assert_eq!(once.model, again.model);
    }
    let (once, again) = (&once[1], &again[1]);
    assert_eq!(once.passed, again.passed);
}

#[test]
fn no_lane_change_is_served_inside_the_envelope_and_the_count_would_see_one() {
    let limits = Limits {
        min_rear_gap_m: 10.0,
        min_rear_time_gap_s: 1.0,
    };
    let report = run(4, 40, &additive(), &[("uniform", 1.0)], limits).unwrap();
    let row = &report.strategies[0];
    assert_eq!(row.envelope_violations, 0, "{row:?}");
    assert!(row.constrained > 0.1, "{row:?}");
    // The same contexts with the envelope off, counted against the same limits.
    let users = users();
    let settings = additive();
    let unguarded = Loop {
        settings: &settings,
        decisions: DecisionSettings {
            exploration: Exploration::UNIFORM,
            envelope: Envelope::OFF,
        },
        explore: true,
        limits,
    };
    let (states, _) = follow_all(&users[..4], 4, 20, &unguarded);
    assert!(states.iter().map(|s| s.violations).sum::<usize>() > 0);
    assert!(
        run(
            4,
            10,
            &additive(),
            &[],
            Limits {
                min_rear_gap_m: -1.0,
                ..limits
            }
        )
        .is_err()
    );
}

//! Property tests of the learning core's invariants.

use proptest::prelude::*;

use crate::domain::action::{Action, Reward};
use crate::domain::context::{Context, FEATURES, paper_grid};
use crate::learn::Feedback;
use crate::learn::consistency::consistency;
use crate::learn::hyperparams::Hyperparams;
use crate::learn::trainer::train;

fn context() -> impl Strategy<Value = Context> {
    (0.0..=1000.0f64, 0.0..=1000.0f64, 0.0..=400.0f64)
        .prop_map(|(a, b, c)| Context::new([a, b, c]).expect("generated within bounds"))
}

fn feedback() -> impl Strategy<Value = Feedback> {
    (context(), any::<bool>(), any::<bool>()).prop_map(|(context, change, agree)| Feedback {
        context,
        action: if change {
            Action::LaneChange
        } else {
            Action::LaneKeep
        },
        reward: if agree {
            Reward::Agree
        } else {
            Reward::Disagree
        },
        propensity: None,
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn training_never_yields_nan_or_outputs_outside_the_unit_interval(
        training in prop::collection::vec(feedback(), 1..60),
        validation in prop::collection::vec(feedback(), 1..20),
        probes in prop::collection::vec(context(), 1..20),
        seed in any::<u64>(),
    ) {
        let hp = Hyperparams { step_cap: 1500, ..Hyperparams::default() }.validate().unwrap();
        let trained = train(&training, &validation, &hp, seed).unwrap();
        prop_assert!(trained.policy.to_vec().iter().all(|p| p.is_finite()));
        for c in probes.iter().chain(paper_grid().iter()) {
            let s = trained.policy.scores(c);
            prop_assert!((0.0..=1.0).contains(&s.lane_change), "{s:?}");
            prop_assert!((0.0..=1.0).contains(&s.lane_keep), "{s:?}");
        }
        prop_assert!(trained.report.objective.is_finite());
    }

    #[test]
    fn the_consistency_ratio_is_in_the_unit_interval_or_unknown(
        trials in prop::collection::vec(feedback(), 0..200),
    ) {
        let c = consistency(&trials);
        prop_assert!(c.consistent_pairs <= c.pairs);
        match c.ratio() {
            Some(r) => prop_assert!((0.0..=1.0).contains(&r)),
            None => prop_assert_eq!(c.pairs, 0),
        }
    }

    #[test]
    fn contexts_outside_the_accepted_bounds_are_refused(
        value in prop_oneof![-1e6..-1e-9f64, 1_000.000_001..1e6f64],
        index in 0usize..3,
    ) {
        let mut values = [50.0, 20.0, 90.0];
        values[index] = value;
        let errors = Context::new(values).unwrap_err();
        prop_assert_eq!(errors.len(), 1);
        prop_assert_eq!(errors[0].field(), FEATURES[index].name);
    }
}

#[test]
fn normalisation_maps_the_paper_grid_into_the_unit_interval() {
    for c in paper_grid() {
        for x in c.normalised() {
            assert!((0.0..=1.0).contains(&x), "{c:?} → {x}");
        }
    }
}

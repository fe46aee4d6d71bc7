use std::sync::Arc;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::learn::features::Basis;
use crate::learn::model::{Blend, LogisticModel};

/// An additive model whose every weight is `c`: each feature's two hat values sum to one,
/// so its logit is 3c everywhere.
fn constant(c: f64) -> Model {
    Model::Logistic(Arc::new(
        LogisticModel::new(Basis::Additive, vec![c; Basis::Additive.len()]).unwrap(),
    ))
}

fn contexts(n: usize, seed: u64) -> Vec<[f64; N_FEATURES]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
        .collect()
}

#[test]
fn logistic_members_vote_by_the_sign_of_their_logit_and_a_blend_by_its_preference() {
    let members: Vec<Model> = [-1.0, -0.5, 0.2, 0.4, 0.6, 0.9, 2.0, -0.1]
        .into_iter()
        .map(constant)
        .collect();
    let alone = Ensemble::new(constant(0.3), &members).unwrap();
    assert_eq!(alone.members(), 8);
    for x in contexts(50, 1) {
        let votes = alone.votes_normalised(&x);
        assert_eq!((votes.lane_change, votes.members), (5, 8));
        assert_eq!(votes.share(Action::LaneKeep), 3.0 / 8.0);
    }
    // Blended half and half with a population whose logit is −3 (preference 0.047): only
    // members whose own preference is above 0.953 (logit 3c > 3.0, so c > 1) still pick
    // lane_change.
    let blended = Model::Blend(Arc::new(Blend {
        personal: constant(0.3),
        population: constant(-1.0),
        population_version: 2,
        weight: 0.5,
    }));
    let ensemble = Ensemble::new(blended, &members).unwrap();
    for x in contexts(50, 2) {
        assert_eq!(ensemble.votes_normalised(&x).lane_change, 1);
    }
}

#[test]
fn paper_members_vote_as_their_networks_decide() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let networks: Vec<Policy> = (0..8)
        .map(|_| {
            let w: Vec<f64> = (0..Policy::PARAMS)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            Policy::from_slice(&w).unwrap()
        })
        .collect();
    let members: Vec<Model> = networks.iter().map(|p| Model::paper(*p)).collect();
    let ensemble = Ensemble::new(members[0].clone(), &members).unwrap();
    let mut checked = 0;
    for x in contexts(2_000, 3) {
        // Parameters narrowed to f32 can flip a decision only at a near tie.
        let near_tie = networks.iter().any(|p| {
            let [change, keep] = p.forward(&x);
            (change - keep).abs() < 1e-4
        });
        if near_tie {
            continue;
        }
        let expected = networks
            .iter()
            .filter(|p| p.decide_normalised(&x) == Action::LaneChange)
            .count() as u32;
        assert_eq!(ensemble.votes_normalised(&x).lane_change, expected);
        checked += 1;
    }
    assert!(checked > 1_900, "{checked}");
}

#[test]
fn an_ensemble_round_trips_and_its_form_is_checked() {
    let members: Vec<Model> = [0.125, -0.375, 1.5].into_iter().map(constant).collect();
    let model = Model::Ensemble(Arc::new(Ensemble::new(constant(0.25), &members).unwrap()));
    let text = serde_json::to_string(&model).unwrap();
    assert!(
        text.starts_with(r#"{"model":{"learner":"additive""#),
        "{text}"
    );
    assert!(text.contains(r#""members":[[0.125,"#), "{text}");
    assert_eq!(serde_json::from_str::<Model>(&text).unwrap(), model);
    assert_eq!(model.greedy(), &constant(0.25));
    assert_eq!(model.members(), 3);
    let plain = r#"{"learner":"additive","format":1,"weights":[0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]}"#;
    for bad in [
        format!(r#"{{"model":{plain},"members":[]}}"#),
        format!(r#"{{"model":{plain},"members":[[1.0,2.0]]}}"#),
        format!(r#"{{"model":{text},"members":[[1.0]]}}"#),
        format!(r#"{{"model":{{"personal":{text},"prior":{{}}}},"members":[[1.0]]}}"#),
    ] {
        assert!(serde_json::from_str::<Model>(&bad).is_err(), "{bad}");
    }
    let too_many = vec![constant(0.0); MAX_MEMBERS + 1];
    assert!(Ensemble::new(constant(0.0), &too_many).is_err());
}

#[test]
fn a_bootstrap_draws_with_replacement_from_its_seed() {
    let a = bootstrap(200, 9);
    assert_eq!(a, bootstrap(200, 9));
    assert_ne!(a, bootstrap(200, 10));
    assert_eq!(a.len(), 200);
    assert!(a.iter().all(|&i| i < 200));
    let distinct: std::collections::HashSet<_> = a.iter().collect();
    // About 1 − 1/e of the events appear in a resample.
    assert!((110..150).contains(&distinct.len()), "{}", distinct.len());
    assert_eq!(bootstrap(1_000_000, 1).len(), MAX_RESAMPLE);
    assert!(bootstrap(0, 1).is_empty());
}

use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn a_paper_model_keeps_the_networks_serialised_form() {
    let policy = Policy::init(&mut ChaCha8Rng::seed_from_u64(3));
    let model = Model::paper(policy);
    let text = serde_json::to_string(&model).unwrap();
    assert_eq!(text, serde_json::to_string(&policy).unwrap());
    let back: Model = serde_json::from_str(&text).unwrap();
    assert_eq!(back, model);
}

#[test]
fn a_logistic_model_round_trips_bit_for_bit_and_checks_its_form() {
    let weights: Vec<f64> = (0..Basis::Grid.len())
        .map(|i| i as f64 / 7.0 - 3.1)
        .collect();
    let model = Model::Logistic(Arc::new(
        LogisticModel::new(Basis::Grid, weights.clone()).unwrap(),
    ));
    let text = serde_json::to_string(&model).unwrap();
    assert!(text.starts_with(r#"{"learner":"grid","format":1,"weights":["#));
    let back: Model = serde_json::from_str(&text).unwrap();
    assert_eq!(back, model);
    for bad in [
        r#"{"learner":"grid","format":2,"weights":[]}"#,
        r#"{"learner":"grid","format":1,"weights":[1.0]}"#,
        r#"{"learner":"paper","format":1,"weights":[1.0]}"#,
        r#"{"learner":"spline","format":1,"weights":[1.0]}"#,
    ] {
        assert!(serde_json::from_str::<Model>(bad).is_err(), "{bad}");
    }
}

#[test]
fn a_logistic_decision_follows_the_sign_of_the_logit_and_a_tie_keeps_the_lane() {
    let zero = Model::Logistic(Arc::new(
        LogisticModel::new(Basis::Additive, vec![0.0; Basis::Additive.len()]).unwrap(),
    ));
    assert_eq!(zero.decide_normalised(&[0.2, 0.5, 0.5]), Action::LaneKeep);
    let scores = zero.evaluate_normalised(&[0.2, 0.5, 0.5]).1;
    assert_eq!((scores.lane_change, scores.lane_keep), (0.5, 0.5));
    let change = Model::Logistic(Arc::new(
        LogisticModel::new(Basis::Additive, vec![0.1; Basis::Additive.len()]).unwrap(),
    ));
    assert_eq!(
        change.decide_normalised(&[0.2, 0.5, 0.5]),
        Action::LaneChange
    );
    assert!(change.evaluate_normalised(&[0.2, 0.5, 0.5]).1.lane_change > 0.5);
}

#[test]
fn a_blend_mixes_preferences_by_its_weight_and_round_trips() {
    let constant = |value: f64| {
        Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Additive, vec![value; Basis::Additive.len()]).unwrap(),
        ))
    };
    // Personal leans to lane_change (logit 3 × 0.2 = 0.6), population to lane_keep (−3).
    let (personal, population) = (constant(0.2), constant(-1.0));
    let x = [0.3, 0.6, 0.5];
    let (p, q) = (
        personal.preference_normalised(&x),
        population.preference_normalised(&x),
    );
    for (weight, expected) in [(0.9, Action::LaneChange), (0.2, Action::LaneKeep)] {
        let model = Model::Blend(Arc::new(Blend {
            personal: personal.clone(),
            population: population.clone(),
            population_version: 4,
            weight,
        }));
        let (action, scores) = model.evaluate_normalised(&x);
        assert_eq!(action, expected);
        assert!((scores.lane_change - (weight * p + (1.0 - weight) * q)).abs() < 1e-15);
        assert_eq!(model.learner(), LearnerName::Additive);
        let text = serde_json::to_string(&model).unwrap();
        assert!(text.contains(r#""population_version":4"#), "{text}");
        assert_eq!(serde_json::from_str::<Model>(&text).unwrap(), model);
    }
    let nested = r#"{"personal":{"personal":{"format":1,"params":[]},"prior":{}},"prior":{}}"#;
    assert!(serde_json::from_str::<Model>(nested).is_err());
}

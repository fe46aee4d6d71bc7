use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn batch(rng: &mut ChaCha8Rng, n: usize) -> Vec<Sample> {
    (0..n)
        .map(|_| Sample {
            x: [
                rng.random_range(-0.5..1.5),
                rng.random_range(-0.5..1.5),
                rng.random_range(-0.5..1.5),
            ],
            arm: rng.random_range(0..2u32) as usize,
            reward: if rng.random_bool(0.5) { 1.0 } else { -1.0 },
        })
        .collect()
}

#[test]
fn gradient_matches_central_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..20 {
        let policy = Policy::init(&mut rng);
        let samples = batch(&mut rng, 32);
        let analytic = policy.gradient(&samples).to_vec();
        let theta = policy.to_vec();
        let h = 1e-6;
        for i in 0..Policy::PARAMS {
            let mut plus = theta.clone();
            plus[i] += h;
            let mut minus = theta.clone();
            minus[i] -= h;
            let jp = Policy::from_slice(&plus).unwrap().objective(&samples);
            let jm = Policy::from_slice(&minus).unwrap().objective(&samples);
            let numeric = (jp - jm) / (2.0 * h);
            assert!(
                (numeric - analytic[i]).abs() < 1e-7,
                "parameter {i}: numeric {numeric} vs analytic {}",
                analytic[i]
            );
        }
    }
}

#[test]
fn ascent_along_the_gradient_increases_the_objective() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut policy = Policy::init(&mut rng);
    let samples = batch(&mut rng, 32);
    let before = policy.objective(&samples);
    let g = policy.gradient(&samples);
    policy.ascend(&g, 0.01);
    assert!(policy.objective(&samples) > before);
}

#[test]
fn a_tie_goes_to_lane_keep() {
    let zero = Policy::from_slice(&[0.0; Policy::PARAMS]).unwrap();
    assert_eq!(zero.forward(&[0.3, 0.2, 0.1]), [0.5, 0.5]);
    assert_eq!(zero.decide_normalised(&[0.3, 0.2, 0.1]), Action::LaneKeep);
    let mut values = [0.0; Policy::PARAMS];
    values[Policy::PARAMS - 2] = 0.1; // b2[lane_change]
    let prefers_change = Policy::from_slice(&values).unwrap();
    assert_eq!(
        prefers_change.decide_normalised(&[0.0; 3]),
        Action::LaneChange
    );
    // Logits 40 and 39 differ, but both outputs round to 1: a tie.
    values[Policy::PARAMS - 2..].copy_from_slice(&[40.0, 39.0]);
    let saturated = Policy::from_slice(&values).unwrap();
    assert_eq!(saturated.forward(&[0.0; 3]), [1.0, 1.0]);
    assert_eq!(saturated.decide_normalised(&[0.0; 3]), Action::LaneKeep);
}

#[test]
fn deciding_by_logits_first_agrees_with_comparing_the_outputs() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for scale in [1.0, 30.0, 1e4] {
        for _ in 0..20_000 {
            let values: Vec<f64> = (0..Policy::PARAMS)
                .map(|_| scale * rng.random_range(-1.0..1.0))
                .collect();
            let policy = Policy::from_slice(&values).unwrap();
            let x = [(); 3].map(|_| rng.random_range(0.0..1.0));
            let [lc, lk] = policy.forward(&x);
            let by_outputs = if lc > lk {
                Action::LaneChange
            } else {
                Action::LaneKeep
            };
            assert_eq!(policy.decide_normalised(&x), by_outputs, "{values:?} {x:?}");
        }
    }
}

#[test]
fn serialised_form_round_trips_bit_for_bit_and_checks_its_version() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let policy = Policy::init(&mut rng);
    let text = serde_json::to_string(&policy).unwrap();
    assert!(text.starts_with("{\"format\":1,"));
    let back: Policy = serde_json::from_str(&text).unwrap();
    assert_eq!(back.to_vec(), policy.to_vec());
    let wrong = text.replacen("\"format\":1", "\"format\":9", 1);
    assert!(serde_json::from_str::<Policy>(&wrong).is_err());
    assert!(serde_json::from_str::<Policy>(r#"{"format":1,"params":[1.0]}"#).is_err());
}

use super::*;

fn draws(n: u64) -> impl Iterator<Item = u64> {
    // SplitMix64 of a counter: well spread, as a decision's mixed nonce is.
    use crate::learn::seeds::{GOLDEN, scramble};
    (0..n).map(|i| scramble(i.wrapping_mul(GOLDEN)))
}

#[test]
fn epsilon_takes_the_other_arm_at_half_epsilon_and_says_so_in_its_propensity() {
    let e = Exploration::new("epsilon", 0.2, 8, 0.05).unwrap();
    let n = 200_000;
    let mut other = 0;
    let mut explored = 0;
    for draw in draws(n) {
        let c = e.choose(Some(Action::LaneKeep), None, draw);
        assert_eq!(c.strategy, Strategy::Epsilon);
        if c.action == Action::LaneChange {
            other += 1;
            assert_eq!(c.propensity, 0.1);
            assert!(c.explored);
        } else {
            assert_eq!(c.propensity, 0.9);
        }
        explored += u64::from(c.explored);
    }
    let other = other as f64 / n as f64;
    let explored = explored as f64 / n as f64;
    assert!((other - 0.1).abs() < 0.005, "{other}");
    assert!((explored - 0.2).abs() < 0.005, "{explored}");
}

#[test]
fn without_a_model_or_under_uniform_the_coin_decides() {
    for e in [
        Exploration::UNIFORM,
        Exploration::new("epsilon", 0.1, 8, 0.05).unwrap(),
    ] {
        let mut changes = 0;
        for draw in draws(10_000) {
            let greedy = (e.strategy() == Strategy::Uniform).then_some(Action::LaneKeep);
            let c = e.choose(greedy, None, draw);
            assert_eq!(
                (c.strategy, c.propensity, c.explored),
                (Strategy::Uniform, 0.5, true)
            );
            changes += u32::from(c.action == Action::LaneChange);
        }
        assert!((4_800..5_200).contains(&changes), "{changes}");
    }
}

#[test]
fn settings_are_checked() {
    assert!(
        Exploration::new("thomson", 0.1, 8, 0.05)
            .unwrap_err()
            .contains("unknown")
    );
    assert!(
        Exploration::new("epsilon", 0.0, 8, 0.05)
            .unwrap_err()
            .contains("--epsilon")
    );
    assert!(Exploration::new("epsilon", 1.5, 8, 0.05).is_err());
    assert!(Exploration::new("epsilon", f64::NAN, 8, 0.05).is_err());
    assert!(Exploration::new("epsilon", 1.0, 8, 0.05).is_ok());
    for (members, min) in [(1, 0.05), (65, 0.05), (8, 0.0), (8, 0.5), (8, f64::NAN)] {
        assert!(
            Exploration::new("thompson", 0.1, members, min).is_err(),
            "{members} {min}"
        );
    }
    let t = Exploration::new("thompson", 0.1, 8, 0.05).unwrap();
    assert_eq!(t.ensemble_members(), 8);
    assert_eq!(
        Exploration::new("epsilon", 0.1, 8, 0.05)
            .unwrap()
            .ensemble_members(),
        0
    );
}

/// Draws Thompson choices for `lane_change` votes of 8 members: the share of lane changes,
/// and every choice.
fn thompson_draws(e: &Exploration, lane_change: u32, n: u64) -> (f64, Vec<Choice>) {
    let votes = Votes {
        lane_change,
        members: 8,
    };
    let choices: Vec<Choice> = draws(n)
        .map(|d| e.choose(Some(Action::LaneKeep), Some(votes), d))
        .collect();
    let changes = choices
        .iter()
        .filter(|c| c.action == Action::LaneChange)
        .count();
    (changes as f64 / n as f64, choices)
}

#[test]
fn thompson_follows_the_members_share_and_its_propensity_is_the_exact_frequency() {
    let e = Exploration::new("thompson", 0.1, 8, 0.05).unwrap();
    for (lane_change, expected) in [(0, 0.05), (1, 0.125), (3, 0.375), (6, 0.75), (8, 0.95)] {
        let (share, choices) = thompson_draws(&e, lane_change, 100_000);
        assert!((share - expected).abs() < 0.006, "{lane_change}: {share}");
        for c in choices {
            assert_eq!(c.strategy, Strategy::Thompson);
            let p = if c.action == Action::LaneChange {
                expected
            } else {
                1.0 - expected
            };
            assert!((c.propensity - p).abs() < 1e-12, "{c:?} {p}");
            // The model's own arm here is lane_keep: anything else was explored.
            assert_eq!(c.explored, c.action == Action::LaneChange);
        }
    }
}

#[test]
fn thompson_mixes_in_the_coin_only_as_far_as_the_minimum_propensity_needs() {
    // With 32 members one vote is 1/32 < 0.05: lifted to exactly 0.05.
    let e = Exploration::new("thompson", 0.1, 32, 0.05).unwrap();
    let votes = Votes {
        lane_change: 1,
        members: 32,
    };
    let change = draws(50_000)
        .map(|d| e.choose(Some(Action::LaneKeep), Some(votes), d))
        .find(|c| c.action == Action::LaneChange)
        .unwrap();
    assert!((change.propensity - 0.05).abs() < 1e-12, "{change:?}");
    // Without votes (a model without an ensemble) thompson is ε-greedy.
    let fallback = e.choose(Some(Action::LaneKeep), None, 12345);
    assert_eq!(fallback.strategy, Strategy::Epsilon);
    // Without a model it is the coin.
    assert_eq!(e.choose(None, None, 12345).strategy, Strategy::Uniform);
}

#[test]
fn codes_round_trip() {
    for s in [
        Strategy::Greedy,
        Strategy::Uniform,
        Strategy::Epsilon,
        Strategy::Thompson,
    ] {
        assert_eq!(Strategy::from_code(s.code()), Some(s));
    }
    assert_eq!(Strategy::from_code(7), None);
}

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::domain::action::Action;
use crate::domain::context::Context;

/// `n` decisions answered by a user who wants `lane_change` in a random half of contexts,
/// answers wrongly with probability 0.1 and says "yes" regardless with probability `bias`;
/// the arm is drawn with a propensity that varies from 0.05 to 0.95 (`None`: served
/// greedily, the wanted arm, propensity 1).
fn answers(n: usize, bias: f64, randomized: bool, seed: u64) -> Vec<Feedback> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let wanted = if rng.random_bool(0.5) {
                Action::LaneChange
            } else {
                Action::LaneKeep
            };
            let (action, propensity) = if randomized {
                let p_change = [0.05, 0.3, 0.5, 0.8, 0.95][rng.random_range(0..5)];
                if rng.random_bool(p_change) {
                    (Action::LaneChange, p_change)
                } else {
                    (Action::LaneKeep, 1.0 - p_change)
                }
            } else {
                (wanted, 1.0)
            };
            let honest = (action == wanted) != rng.random_bool(0.1);
            let yes = rng.random_bool(bias) || honest;
            Feedback {
                context: Context::new([50.0, 30.0, 90.0]).unwrap(),
                action,
                reward: if yes { Reward::Agree } else { Reward::Disagree },
                propensity: Some(propensity),
            }
        })
        .collect()
}

#[test]
fn the_yes_sum_is_one_for_answers_by_a_rule_and_one_plus_the_bias_otherwise() {
    for (bias, expected) in [(0.0, 1.0), (0.3, 1.3), (0.6, 1.6)] {
        let check = AnswerCheck::of(&answers(40_000, bias, true, 1));
        assert_eq!((check.logged, check.randomized), (40_000, 40_000));
        assert!(
            (check.yes_sum - expected).abs() < 4.0 * check.standard_error,
            "{bias}: {check:?}"
        );
    }
}

#[test]
fn the_check_passes_rule_followers_and_fails_answer_bias_on_300_decisions() {
    let passed = (0..20)
        .filter(|s| AnswerCheck::of(&answers(300, 0.0, true, *s)).judge().0)
        .count();
    assert!(passed >= 18, "{passed} of 20 rule followers passed");
    let caught = (0..20)
        .filter(|s| {
            !AnswerCheck::of(&answers(300, 0.6, true, 100 + *s))
                .judge()
                .0
        })
        .count();
    assert!(caught >= 18, "{caught} of 20 biased users caught");
    let (ok, reason) = AnswerCheck::of(&answers(300, 0.6, true, 7)).judge();
    assert!(!ok && reason.contains("answer bias"), "{reason}");
}

#[test]
fn greedy_serving_alone_cannot_rule_out_bias_and_unlogged_feedback_skips() {
    let (ok, reason) = AnswerCheck::of(&answers(200, 0.0, false, 3)).judge();
    assert!(!ok, "{reason}");
    assert!(
        reason.contains("0 of 200 logged decisions were randomized"),
        "{reason}"
    );
    let mut unlogged = answers(200, 0.9, true, 4);
    for f in &mut unlogged {
        f.propensity = None;
    }
    let (ok, reason) = AnswerCheck::of(&unlogged).judge();
    assert!(ok && reason.contains("skipped: 0 logged"), "{reason}");
}

//! Simulated in-vehicle users following the paper's protocol (Section III).
//!
//! A subject accepts a lane change when the rear gap is at least a speed-dependent minimum and
//! the slower car ahead is close enough to bother them; it keeps the lane otherwise. Answers
//! are noisy in two ways seen in the paper: indecision near the subject's own boundary
//! (contexts where one grid step on any feature flips the preference) plus a small slip rate
//! everywhere, and, for an unreliable subject, a bias to answer "yes" whatever the car did.

use rand::seq::SliceRandom;
use rand::{Rng, RngExt};

use crate::domain::action::{Action, Reward};
use crate::domain::context::{Context, FEATURES, paper_grid};
use crate::learn::{Demonstration, Feedback};

/// A simulated subject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subject {
    /// Display name (S1 …).
    pub name: &'static str,
    /// Rear gap needed to change lanes when car #2 drives 80 km/h, m.
    pub min_rear_gap_m: f64,
    /// Extra rear gap needed per km/h of car #2 above 80 km/h, m.
    pub rear_gap_per_kph: f64,
    /// A lane change is only wanted when the slower car ahead is at most this far, m.
    pub max_front_gap_m: f64,
    /// Probability of a wrong answer anywhere.
    pub slip: f64,
    /// Probability of a wrong answer in a borderline context.
    pub borderline_error: f64,
    /// Probability of answering "yes" regardless of the action.
    pub yes_bias: f64,
}

/// The default panel: consistency ratios near the paper's 89 %, 86.7 %, 78.7 % and 44 %.
pub const PANEL: [Subject; 4] = [
    // Cautious: wants a long rear gap, more so when car #2 is fast.
    Subject {
        name: "S1",
        min_rear_gap_m: 30.0,
        rear_gap_per_kph: 1.0,
        max_front_gap_m: 70.0,
        slip: 0.02,
        borderline_error: 0.12,
        yes_bias: 0.0,
    },
    // Eager: changes lanes in almost any gap.
    Subject {
        name: "S2",
        min_rear_gap_m: 20.0,
        rear_gap_per_kph: 0.5,
        max_front_gap_m: 80.0,
        slip: 0.03,
        borderline_error: 0.16,
        yes_bias: 0.0,
    },
    // In between, and less decisive.
    Subject {
        name: "S3",
        min_rear_gap_m: 25.0,
        rear_gap_per_kph: 0.75,
        max_front_gap_m: 80.0,
        slip: 0.05,
        borderline_error: 0.25,
        yes_bias: 0.0,
    },
    // Answer-biased: says "yes" to most things, so both actions in a context often get "yes".
    Subject {
        name: "S4",
        min_rear_gap_m: 20.0,
        rear_gap_per_kph: 1.0,
        max_front_gap_m: 70.0,
        slip: 0.05,
        borderline_error: 0.2,
        yes_bias: 0.52,
    },
];

/// Contexts in the designated test set (the paper's second session).
pub const TEST_CONTEXTS: usize = 48;

impl Subject {
    /// The subject's noiseless preference in `context`.
    pub fn preference(&self, context: &Context) -> Action {
        let [front, rear, speed] = context.values();
        let needed = self.min_rear_gap_m + self.rear_gap_per_kph * (speed - 80.0).max(0.0);
        if rear >= needed && front <= self.max_front_gap_m {
            Action::LaneChange
        } else {
            Action::LaneKeep
        }
    }

    /// Whether one grid step on some feature flips the preference.
    pub fn is_borderline(&self, context: &Context) -> bool {
        let here = self.preference(context);
        let values = context.values();
        (0..values.len()).any(|i| {
            [-1.0, 1.0].into_iter().any(|sign| {
                let mut moved = values;
                moved[i] += sign * FEATURES[i].quantum;
                Context::new(moved).is_ok_and(|c| self.preference(&c) != here)
            })
        })
    }

    /// Probability of a wrong answer in `context`.
    pub fn error_rate(&self, context: &Context) -> f64 {
        if self.is_borderline(context) {
            self.borderline_error
        } else {
            self.slip
        }
    }

    /// What the subject wants in one trial: the preference, flipped by indecision or a slip.
    pub fn wanted<R: Rng + ?Sized>(&self, context: &Context, rng: &mut R) -> Action {
        let preference = self.preference(context);
        if rng.random_bool(self.error_rate(context)) {
            preference.other()
        } else {
            preference
        }
    }

    /// The subject's yes/no key after the car did `action`.
    pub fn answer<R: Rng + ?Sized>(
        &self,
        context: &Context,
        action: Action,
        rng: &mut R,
    ) -> Reward {
        if rng.random_bool(self.yes_bias) {
            return Reward::Agree;
        }
        if self.wanted(context, rng) == action {
            Reward::Agree
        } else {
            Reward::Disagree
        }
    }
}

/// One subject's data from the paper's two sessions.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    /// Every grid context with both actions (180 trials) in a shuffled order, with event ids.
    pub feedback: Vec<(String, Feedback)>,
    /// 48 distinct grid contexts with the subject's designated action.
    pub test_set: Vec<Demonstration>,
}

/// Runs the paper's protocol for `subject`.
pub fn run_protocol<R: Rng + ?Sized>(subject: &Subject, rng: &mut R) -> Session {
    let grid = paper_grid();
    let mut trials: Vec<(Context, Action)> = grid
        .iter()
        .flat_map(|c| Action::ALL.map(|a| (*c, a)))
        .collect();
    trials.shuffle(rng);
    let feedback = trials
        .into_iter()
        .enumerate()
        .map(|(t, (context, action))| {
            let reward = subject.answer(&context, action, rng);
            let id = format!("{}-fb-{t:03}", subject.name);
            (
                id,
                Feedback {
                    context,
                    action,
                    reward,
                    propensity: None,
                },
            )
        })
        .collect();
    let mut contexts = grid;
    contexts.shuffle(rng);
    let test_set = contexts
        .into_iter()
        .take(TEST_CONTEXTS)
        .map(|context| Demonstration {
            context,
            action: subject.wanted(&context, rng),
        })
        .collect();
    Session { feedback, test_set }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::consistency::consistency;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_protocol_has_180_trials_and_48_distinct_test_contexts() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let s = run_protocol(&PANEL[0], &mut rng);
        assert_eq!(s.feedback.len(), 180);
        assert_eq!(s.test_set.len(), TEST_CONTEXTS);
        let cells: std::collections::HashSet<_> =
            s.test_set.iter().map(|d| d.context.cell()).collect();
        assert_eq!(cells.len(), TEST_CONTEXTS);
        let pairs = consistency(s.feedback.iter().map(|(_, f)| f)).pairs;
        assert_eq!(pairs, 90);
    }

    #[test]
    fn a_noiseless_subject_is_perfectly_consistent_and_an_always_yes_one_is_not() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let clean = Subject {
            slip: 0.0,
            borderline_error: 0.0,
            ..PANEL[0]
        };
        let s = run_protocol(&clean, &mut rng);
        assert_eq!(
            consistency(s.feedback.iter().map(|(_, f)| f)).ratio(),
            Some(1.0)
        );
        let yes = Subject {
            yes_bias: 1.0,
            ..PANEL[0]
        };
        let s = run_protocol(&yes, &mut rng);
        assert_eq!(
            consistency(s.feedback.iter().map(|(_, f)| f)).ratio(),
            Some(0.0)
        );
    }

    #[test]
    fn the_subjects_have_different_tactics() {
        let grid = paper_grid();
        let changes = |s: &Subject| {
            grid.iter()
                .filter(|c| s.preference(c) == Action::LaneChange)
                .count()
        };
        let [s1, s2, s3] = [changes(&PANEL[0]), changes(&PANEL[1]), changes(&PANEL[2])];
        assert!(s1 < s3 && s3 < s2, "{s1} {s3} {s2}");
    }
}

//! The consistency ratio of a user's feedback (`docs/gate.md`).
//!
//! Trials are grouped by their context's grid cell; every pair of trials in a group is a
//! comparison, consistent when both imply the same true action. Counting pairs rather than
//! majorities keeps a random answerer near 0.5 however many trials share a cell; answer bias
//! (the same answer to both actions) drives the ratio below 0.5.

use std::collections::HashMap;

use super::Feedback;

/// Pair counts behind a consistency ratio.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Consistency {
    /// Pairs of trials in the same cell.
    pub pairs: u64,
    /// Of those, pairs whose implied true actions agree.
    pub consistent_pairs: u64,
}

impl Consistency {
    /// consistent / pairs, or `None` with no pair.
    pub fn ratio(&self) -> Option<f64> {
        (self.pairs > 0).then(|| self.consistent_pairs as f64 / self.pairs as f64)
    }
}

fn pairs(n: u64) -> u64 {
    n * n.saturating_sub(1) / 2
}

/// Counts the pairs over `feedback`.
pub fn consistency<'a>(feedback: impl IntoIterator<Item = &'a Feedback>) -> Consistency {
    // Per cell: how many trials imply lane_change and how many lane_keep.
    let mut cells: HashMap<_, [u64; 2]> = HashMap::new();
    for f in feedback {
        cells.entry(f.context.cell()).or_default()[f.implied_action().index()] += 1;
    }
    let mut total = Consistency::default();
    for [change, keep] in cells.into_values() {
        total.pairs += pairs(change + keep);
        total.consistent_pairs += pairs(change) + pairs(keep);
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::action::{Action, Reward};
    use crate::domain::context::Context;

    fn trial(ctx: [f64; 3], action: Action, reward: Reward) -> Feedback {
        Feedback {
            context: Context::new(ctx).unwrap(),
            action,
            reward,
            propensity: None,
        }
    }

    use Action::{LaneChange as C, LaneKeep as K};
    use Reward::{Agree as Yes, Disagree as No};

    #[test]
    fn yes_and_no_on_opposite_actions_is_consistent() {
        let c = consistency(&[
            trial([50.0, 20.0, 90.0], C, Yes),
            trial([50.0, 20.0, 90.0], K, No),
        ]);
        assert_eq!(
            c,
            Consistency {
                pairs: 1,
                consistent_pairs: 1
            }
        );
        assert_eq!(c.ratio(), Some(1.0));
    }

    #[test]
    fn the_same_answer_to_both_actions_is_inconsistent() {
        let yes = consistency(&[
            trial([50.0, 20.0, 90.0], C, Yes),
            trial([50.0, 20.0, 90.0], K, Yes),
        ]);
        let no = consistency(&[
            trial([50.0, 20.0, 90.0], C, No),
            trial([50.0, 20.0, 90.0], K, No),
        ]);
        assert_eq!(yes.ratio(), Some(0.0));
        assert_eq!(no.ratio(), Some(0.0));
    }

    #[test]
    fn contexts_are_quantised_before_grouping() {
        // 45 → 50 and 54.9 → 50 share a cell; 44.9 → 40 does not.
        let c = consistency(&[
            trial([45.0, 20.0, 90.0], C, Yes),
            trial([54.9, 24.0, 94.9], K, No),
            trial([44.9, 20.0, 90.0], K, Yes),
        ]);
        assert_eq!(
            c,
            Consistency {
                pairs: 1,
                consistent_pairs: 1
            }
        );
    }

    #[test]
    fn no_pair_means_unknown() {
        assert_eq!(consistency(&[]).ratio(), None);
        let single = consistency(&[
            trial([40.0, 10.0, 80.0], C, Yes),
            trial([80.0, 60.0, 100.0], C, Yes),
        ]);
        assert_eq!(single.ratio(), None);
    }

    #[test]
    fn a_cell_of_four_counts_six_pairs() {
        // Three imply lane_change, one implies lane_keep: C(3,2) = 3 consistent of C(4,2) = 6.
        let ctx = [60.0, 30.0, 90.0];
        let c = consistency(&[
            trial(ctx, C, Yes),
            trial(ctx, K, No),
            trial(ctx, C, Yes),
            trial(ctx, K, Yes),
        ]);
        assert_eq!(
            c,
            Consistency {
                pairs: 6,
                consistent_pairs: 3
            }
        );
        assert_eq!(c.ratio(), Some(0.5));
    }
}

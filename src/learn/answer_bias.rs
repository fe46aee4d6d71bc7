//! Whether a user's answers depend on what the car did (`docs/gate.md`, step 2).
//!
//! A user who answers by a rule says "yes" when the action is the one they wanted, so over
//! the two arms in one context P(yes | wanted) + P(yes | not wanted) = 1, whatever their
//! noise or indecision (symmetric noise moves both terms by the same amount). A user who
//! says "yes" with probability b whatever the car did has 1 + b. That sum is estimated without
//! knowing what anyone wanted, by inverse propensity weighting over the randomized decisions
//! (both arms possible, propensity known): the mean of yes / propensity. Greedy serving shows
//! one arm per context, so it cannot tell the two users apart: the evidence needs randomized
//! decisions, which `explore: true` makes.

use super::Feedback;
use super::learner::MAX_IMPORTANCE_WEIGHT;
use crate::domain::action::Reward;

/// Randomized decisions the check needs to judge (and logged ones before it asks for them).
pub const MIN_DECISIONS: u32 = 50;
/// Standard errors the estimate must clear above 1 to count as answer bias.
const Z: f64 = 2.0;

/// The evidence on a user's events.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AnswerCheck {
    /// Events with a known logged propensity.
    pub logged: u32,
    /// Of them, randomized: propensity below 1.
    pub randomized: u32,
    /// Mean of yes / propensity over the randomized ones (1 for answers by a rule).
    pub yes_sum: f64,
    /// Its standard error.
    pub standard_error: f64,
}

impl AnswerCheck {
    /// The evidence in `feedback`.
    pub fn of<'a>(feedback: impl IntoIterator<Item = &'a Feedback>) -> Self {
        let (mut logged, mut n, mut sum, mut squares) = (0u32, 0u32, 0.0, 0.0);
        for f in feedback {
            let Some(p) = f.propensity.filter(|p| *p > 0.0 && p.is_finite()) else {
                continue;
            };
            logged += 1;
            if p >= 1.0 {
                continue;
            }
            let v = if f.reward == Reward::Agree {
                (1.0 / p).min(MAX_IMPORTANCE_WEIGHT)
            } else {
                0.0
            };
            n += 1;
            sum += v;
            squares += v * v;
        }
        let count = f64::from(n.max(1));
        let mean = sum / count;
        let variance = if n > 1 {
            ((squares - count * mean * mean) / (count - 1.0)).max(0.0)
        } else {
            0.0
        };
        Self {
            logged,
            randomized: n,
            yes_sum: mean,
            standard_error: (variance / count).sqrt(),
        }
    }

    /// Whether the answers may be trusted, and the gate's reason line. Skipped below
    /// [`MIN_DECISIONS`] logged decisions (feedback given as context and action, events from
    /// before propensities); failed with that many logged but fewer randomized, since answer
    /// bias cannot be ruled out; failed when the estimate lies more than two standard errors
    /// above 1.
    pub fn judge(&self) -> (bool, String) {
        if self.logged < MIN_DECISIONS {
            return (
                true,
                format!(
                    "answer-bias check skipped: {} logged decisions with known propensities (needs {MIN_DECISIONS})",
                    self.logged
                ),
            );
        }
        if self.randomized < MIN_DECISIONS {
            return (
                false,
                format!(
                    "answer bias cannot be ruled out: {} of {} logged decisions were randomized (needs {MIN_DECISIONS}; serve some with explore: true)",
                    self.randomized, self.logged
                ),
            );
        }
        let low = self.yes_sum - Z * self.standard_error;
        let biased = low > 1.0;
        (
            !biased,
            format!(
                "P(yes | wanted) + P(yes | not wanted) = {:.3} ± {:.3} on {} randomized decisions: {}",
                self.yes_sum,
                self.standard_error,
                self.randomized,
                if biased {
                    "above 1, the answers do not follow the action (answer bias)"
                } else {
                    "consistent with 1, answers that follow the action"
                }
            ),
        )
    }
}

#[cfg(test)]
mod tests;

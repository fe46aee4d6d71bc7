//! Accuracy of a policy on a user's data, and the paper's TABLE III across users.

use super::model::Model;
use super::{Demonstration, Feedback};

/// Share of `feedback` whose implied true action the policy decides; `None` when empty.
pub fn feedback_accuracy(policy: &Model, feedback: &[Feedback]) -> Option<f64> {
    share(
        feedback
            .iter()
            .map(|f| policy.decide(&f.context) == f.implied_action()),
    )
}

/// Share of `demonstrations` whose designated action the policy decides; `None` when empty.
pub fn test_accuracy(policy: &Model, demonstrations: &[Demonstration]) -> Option<f64> {
    share(
        demonstrations
            .iter()
            .map(|d| policy.decide(&d.context) == d.action),
    )
}

fn share(hits: impl Iterator<Item = bool>) -> Option<f64> {
    let (mut n, mut hit) = (0u64, 0u64);
    for h in hits {
        n += 1;
        hit += u64::from(h);
    }
    (n > 0).then(|| hit as f64 / n as f64)
}

/// `matrix[i][j]`: accuracy of model j on test set i; `None` where model j is missing or
/// test set i is empty.
pub fn cross_matrix(
    test_sets: &[&[Demonstration]],
    models: &[Option<&Model>],
) -> Vec<Vec<Option<f64>>> {
    test_sets
        .iter()
        .map(|tests| {
            models
                .iter()
                .map(|m| m.and_then(|p| test_accuracy(p, tests)))
                .collect()
        })
        .collect()
}

/// Mean of the non-null diagonal (customized) and off-diagonal (non-customized) cells.
pub fn customized_means(matrix: &[Vec<Option<f64>>]) -> (Option<f64>, Option<f64>) {
    let mut diagonal = Vec::new();
    let mut off = Vec::new();
    for (i, row) in matrix.iter().enumerate() {
        for (j, cell) in row.iter().enumerate() {
            if let Some(v) = cell {
                if i == j {
                    diagonal.push(*v);
                } else {
                    off.push(*v);
                }
            }
        }
    }
    (mean(&diagonal), mean(&off))
}

/// Arithmetic mean; `None` for no values.
pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::action::{Action, Reward};
    use crate::domain::context::Context;

    fn constant(action: Action) -> Model {
        use crate::learn::network::Policy;
        let mut values = [0.0; Policy::PARAMS];
        values[Policy::PARAMS - 2 + action.index()] = 1.0;
        Model::Paper(Policy::from_slice(&values).unwrap())
    }

    fn demo(front: f64, action: Action) -> Demonstration {
        Demonstration {
            context: Context::new([front, 20.0, 90.0]).unwrap(),
            action,
        }
    }

    #[test]
    fn feedback_accuracy_compares_with_the_implied_action() {
        let keep = constant(Action::LaneKeep);
        let ctx = Context::new([50.0, 20.0, 90.0]).unwrap();
        let fb = [
            Feedback {
                context: ctx,
                action: Action::LaneKeep,
                reward: Reward::Agree,
                propensity: None,
            },
            Feedback {
                context: ctx,
                action: Action::LaneChange,
                reward: Reward::Disagree,
                propensity: None,
            },
            Feedback {
                context: ctx,
                action: Action::LaneChange,
                reward: Reward::Agree,
                propensity: None,
            },
            Feedback {
                context: ctx,
                action: Action::LaneKeep,
                reward: Reward::Disagree,
                propensity: None,
            },
        ];
        assert_eq!(feedback_accuracy(&keep, &fb), Some(0.5));
        assert_eq!(feedback_accuracy(&keep, &fb[..2]), Some(1.0));
        assert_eq!(feedback_accuracy(&keep, &[]), None);
    }

    #[test]
    fn the_matrix_puts_test_sets_in_rows_and_models_in_columns() {
        let change = constant(Action::LaneChange);
        let keep = constant(Action::LaneKeep);
        let a = [
            demo(40.0, Action::LaneChange),
            demo(50.0, Action::LaneChange),
        ];
        let b = [demo(40.0, Action::LaneKeep), demo(50.0, Action::LaneChange)];
        let m = cross_matrix(&[&a, &b], &[Some(&change), Some(&keep), None]);
        assert_eq!(m[0], vec![Some(1.0), Some(0.0), None]);
        assert_eq!(m[1], vec![Some(0.5), Some(0.5), None]);
        let (customized, non_customized) = customized_means(&m);
        assert_eq!(customized, Some(0.75));
        assert_eq!(non_customized, Some(0.25));
    }
}

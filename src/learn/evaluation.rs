//! Accuracy of a policy on a user's data, and the paper's TABLE III across users.

use super::features::Prepared;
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

/// Model decisions below which [`cross_matrix`] stays on the calling thread.
const PARALLEL_FROM: usize = 100_000;

/// `matrix[i][j]`: accuracy of model j on test set i; `None` where model j is missing or
/// test set i is empty.
///
/// 200 users with 48 demonstrations each are 1.9 million decisions (about 0.1 s on one
/// core), so each context is normalised, and its feature rows computed, once rather than
/// once per model, and a large matrix is computed on every core, a band of rows each. The
/// result is the same on any number.
pub fn cross_matrix(
    test_sets: &[&[Demonstration]],
    models: &[Option<&Model>],
) -> Vec<Vec<Option<f64>>> {
    let normalised: Vec<Vec<_>> = test_sets
        .iter()
        .map(|tests| {
            tests
                .iter()
                .map(|d| (Prepared::new(d.context.normalised()), d.action))
                .collect()
        })
        .collect();
    let row = |tests: &Vec<_>| -> Vec<Option<f64>> {
        models
            .iter()
            .map(|m| {
                m.and_then(|p| {
                    share(
                        tests
                            .iter()
                            .map(|(x, action)| p.decide_prepared(x) == *action),
                    )
                })
            })
            .collect()
    };
    let work: usize = normalised.iter().map(Vec::len).sum::<usize>() * models.len();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    if work < PARALLEL_FROM || threads < 2 || normalised.len() < 2 {
        return normalised.iter().map(row).collect();
    }
    let band = normalised.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let bands: Vec<_> = normalised
            .chunks(band)
            .map(|rows| scope.spawn(move || rows.iter().map(row).collect::<Vec<_>>()))
            .collect();
        bands
            .into_iter()
            // A band's panic is a bug in a model's decision; it is the caller's panic too.
            .flat_map(|b| b.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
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

    #[test]
    fn a_large_matrix_on_every_core_is_the_cell_by_cell_one() {
        use crate::learn::features::Basis;
        use crate::learn::model::LogisticModel;
        use crate::learn::network::Policy;
        // 60 users × 60 models × 48 demonstrations: above the parallel threshold.
        let models: Vec<Model> = (0..60)
            .map(|k| {
                let values: Vec<f64> = (0..Policy::PARAMS)
                    .map(|p| (((k * 31 + p * 17) % 13) as f64 - 6.0) / 3.0)
                    .collect();
                match k % 3 {
                    0 => Model::Paper(Policy::from_slice(&values).unwrap()),
                    // The logistic learners take the prepared rows' path.
                    basis => {
                        let basis = if basis == 1 {
                            Basis::Additive
                        } else {
                            Basis::Grid
                        };
                        let weights = (0..basis.len())
                            .map(|w| (((k * 7 + w * 5) % 11) as f64 - 5.0) / 4.0)
                            .collect();
                        Model::Logistic(std::sync::Arc::new(
                            LogisticModel::new(basis, weights).unwrap(),
                        ))
                    }
                }
            })
            .collect();
        let tests: Vec<Vec<Demonstration>> = (0..60)
            .map(|u| {
                (0..48)
                    .map(|d| {
                        let action = if (u + d) % 3 == 0 {
                            Action::LaneChange
                        } else {
                            Action::LaneKeep
                        };
                        Demonstration {
                            context: Context::new([
                                40.0 + ((u * 7 + d) % 40) as f64,
                                10.0 + (d % 50) as f64,
                                60.0 + (u % 40) as f64,
                            ])
                            .unwrap(),
                            action,
                        }
                    })
                    .collect()
            })
            .collect();
        let sets: Vec<&[Demonstration]> = tests.iter().map(Vec::as_slice).collect();
        let mut refs: Vec<Option<&Model>> = models.iter().map(Some).collect();
        refs[5] = None;
        assert!(sets.len() * 48 * refs.len() >= PARALLEL_FROM);
        let m = cross_matrix(&sets, &refs);
        for (i, set) in sets.iter().enumerate() {
            for (j, model) in refs.iter().enumerate() {
                assert_eq!(
                    m[i][j],
                    model.and_then(|p| test_accuracy(p, set)),
                    "{i}, {j}"
                );
            }
        }
    }
}

use super::*;
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;

fn constant(action: Action) -> Model {
    use crate::learn::network::Policy;
    let mut values = [0.0; Policy::PARAMS];
    values[Policy::PARAMS - 2 + action.index()] = 1.0;
    Model::paper(Policy::from_slice(&values).unwrap())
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

/// `n` models of every learner, their weights spread.
fn mixed_models(n: usize) -> Vec<Model> {
    use crate::learn::features::Basis;
    use crate::learn::model::LogisticModel;
    use crate::learn::network::Policy;
    (0..n)
        .map(|k| {
            let values: Vec<f64> = (0..Policy::PARAMS)
                .map(|p| (((k * 31 + p * 17) % 13) as f64 - 6.0) / 3.0)
                .collect();
            match k % 3 {
                0 => Model::paper(Policy::from_slice(&values).unwrap()),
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
        .collect()
}

/// `n` users' 48 demonstrations each, spread over the contexts.
fn spread_tests(n: usize) -> Vec<Vec<Demonstration>> {
    (0..n)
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
        .collect()
}

#[test]
fn a_large_matrix_on_every_core_is_the_cell_by_cell_one() {
    // 60 users × 60 models × 48 demonstrations: above the parallel threshold.
    let models = mixed_models(60);
    let tests = spread_tests(60);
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

#[test]
fn an_update_recomputes_the_changed_rows_and_columns_and_keeps_the_rest() {
    let tests = spread_tests(60);
    let models: Vec<Option<Model>> = mixed_models(60).into_iter().map(Some).collect();
    let mut previous = CrossMatrix::update(None, tests.clone(), models.clone());
    // A marker in cells the update must take as they are, and in cells it must not.
    for (i, j) in [(0, 0), (10, 20), (3, 3), (20, 7), (30, 9)] {
        previous.matrix[i][j] = Some(-1.0);
    }
    let mut tests = tests;
    tests[3].push(demo(45.0, Action::LaneChange));
    let mut models = models;
    models[7] = mixed_models(61).pop();
    models[9] = None;
    let updated = CrossMatrix::update(Some(&previous), tests.clone(), models.clone());
    assert_eq!(updated.matrix[0][0], Some(-1.0));
    assert_eq!(updated.matrix[10][20], Some(-1.0));
    let sets: Vec<&[Demonstration]> = tests.iter().map(Vec::as_slice).collect();
    let refs: Vec<Option<&Model>> = models.iter().map(Option::as_ref).collect();
    let fresh = cross_matrix(&sets, &refs);
    for (i, row) in fresh.iter().enumerate() {
        for (j, cell) in row.iter().enumerate() {
            if [(0, 0), (10, 20)].contains(&(i, j)) {
                continue;
            }
            assert_eq!(updated.matrix[i][j], *cell, "{i}, {j}");
        }
    }
    assert_eq!(updated.matrix[30][9], None);
    // Over other users (another count), nothing is taken from the earlier matrix.
    let fewer = CrossMatrix::update(Some(&previous), tests[..59].to_vec(), models.clone());
    assert_eq!(fewer.matrix[0][0], fresh[0][0]);
}

//! Accuracy of a policy on a user's data, and the paper's TABLE III across users.

use super::features::Prepared;
use super::model::Model;
use super::{Demonstration, Feedback};
use crate::domain::action::Action;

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
    let plan = vec![Row::Full; test_sets.len()];
    compute_rows(test_sets, models, &plan)
}

/// A cross matrix with the test sets and models it was computed from, so that the next one
/// over the same users computes only the cells a change reached: a user's new demonstration
/// is one row, a newly published model one column.
#[derive(Debug, Clone, Default)]
pub struct CrossMatrix {
    tests: Vec<Vec<Demonstration>>,
    models: Vec<Option<Model>>,
    /// `matrix[i][j]`, as [`cross_matrix`] computes it.
    pub matrix: Vec<Vec<Option<f64>>>,
}

impl CrossMatrix {
    /// The test sets, a row each.
    pub fn tests(&self) -> &[Vec<Demonstration>] {
        &self.tests
    }

    /// The matrix of `tests` × `models`, taking from `previous` (computed over the same users
    /// in the same order) every cell whose test set and model are unchanged. Cells are
    /// compared by their inputs, so the result is [`cross_matrix`]'s whatever changed.
    pub fn update(
        previous: Option<&Self>,
        tests: Vec<Vec<Demonstration>>,
        models: Vec<Option<Model>>,
    ) -> Self {
        let previous =
            previous.filter(|p| p.tests.len() == tests.len() && p.models.len() == models.len());
        let changed: Vec<usize> = previous.map_or_else(Vec::new, |p| {
            (0..models.len())
                .filter(|&j| p.models[j] != models[j])
                .collect()
        });
        let plan: Vec<Row> = match previous {
            Some(p) => (0..tests.len())
                .map(|i| {
                    if p.tests[i] != tests[i] {
                        Row::Full
                    } else if changed.is_empty() {
                        Row::Same(&p.matrix[i])
                    } else {
                        Row::Columns(&p.matrix[i], &changed)
                    }
                })
                .collect(),
            None => vec![Row::Full; tests.len()],
        };
        let sets: Vec<&[Demonstration]> = tests.iter().map(Vec::as_slice).collect();
        let refs: Vec<Option<&Model>> = models.iter().map(Option::as_ref).collect();
        let matrix = compute_rows(&sets, &refs, &plan);
        Self {
            tests,
            models,
            matrix,
        }
    }
}

/// What one row of a matrix needs.
#[derive(Debug, Clone, Copy)]
enum Row<'a> {
    /// Every cell.
    Full,
    /// The cells of these columns; the others as in the earlier row.
    Columns(&'a [Option<f64>], &'a [usize]),
    /// Nothing: the earlier row.
    Same(&'a [Option<f64>]),
}

impl Row<'_> {
    /// Model decisions it takes on a test set of `tests`, among `models`.
    fn work(&self, tests: usize, models: usize) -> usize {
        match self {
            Self::Full => tests * models,
            Self::Columns(_, columns) => tests * columns.len(),
            Self::Same(_) => 0,
        }
    }
}

/// The rows of the matrix as `plan` asks, on every core when the work is large.
fn compute_rows(
    test_sets: &[&[Demonstration]],
    models: &[Option<&Model>],
    plan: &[Row],
) -> Vec<Vec<Option<f64>>> {
    let cell = |tests: &[(Prepared, Action)], model: Option<&Model>| {
        model.and_then(|p| {
            share(
                tests
                    .iter()
                    .map(|(x, action)| p.decide_prepared(x) == *action),
            )
        })
    };
    let row = |(tests, plan): (&&[Demonstration], &Row)| -> Vec<Option<f64>> {
        let prepare = || -> Vec<(Prepared, Action)> {
            tests
                .iter()
                .map(|d| (Prepared::new(d.context.normalised()), d.action))
                .collect()
        };
        match plan {
            Row::Full => {
                let tests = prepare();
                models.iter().map(|m| cell(&tests, *m)).collect()
            }
            Row::Columns(earlier, columns) => {
                let tests = prepare();
                let mut cells = earlier.to_vec();
                for &j in *columns {
                    cells[j] = cell(&tests, models[j]);
                }
                cells
            }
            Row::Same(earlier) => earlier.to_vec(),
        }
    };
    let work: usize = test_sets
        .iter()
        .zip(plan)
        .map(|(tests, plan)| plan.work(tests.len(), models.len()))
        .sum();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    if work < PARALLEL_FROM || threads < 2 || test_sets.len() < 2 {
        return test_sets.iter().zip(plan).map(row).collect();
    }
    let band = test_sets.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let bands: Vec<_> = test_sets
            .chunks(band)
            .zip(plan.chunks(band))
            .map(|(sets, plans)| {
                scope.spawn(move || sets.iter().zip(plans).map(row).collect::<Vec<_>>())
            })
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
mod tests;

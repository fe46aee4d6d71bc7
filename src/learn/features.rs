//! Piecewise-linear ("hat") features of the normalised context, for the logistic learners.
//!
//! Each feature is clamped to the paper's level range (0–1 after normalisation) and
//! represented by the two hat functions of the knot interval it falls in, so a model is an
//! interpolation between values at the knots. [`Basis::Additive`] sums one such curve per
//! feature (a threshold on each, and so conjunctions of thresholds); [`Basis::Grid`]
//! interpolates over a 3-D grid of knots (trilinear), so features interact and boundaries
//! bend. A context activates at most [`MAX_ACTIVE`] features, which keeps scoring to a few
//! multiplications and the Hessian of a fit sparse per row.

use serde::{Deserialize, Serialize};

use crate::domain::context::N_FEATURES;

/// Most features one context activates (the corners of a grid cell).
pub const MAX_ACTIVE: usize = 1 << N_FEATURES;

/// Knots per feature of [`Basis::Additive`]: every 1/8 of the level range.
const ADDITIVE_KNOTS: [usize; N_FEATURES] = [9, 9, 9];
/// Knots per feature of [`Basis::Grid`]: front gap, rear gap, rear speed.
const GRID_KNOTS: [usize; N_FEATURES] = [4, 4, 3];

/// A feature map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Basis {
    /// One piecewise-linear curve per feature, summed.
    Additive,
    /// Trilinear interpolation over a grid of knots.
    Grid,
}

/// The active features of one context: indices and values, the rest are zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    index: [u16; MAX_ACTIVE],
    value: [f64; MAX_ACTIVE],
    len: usize,
}

impl Row {
    /// (index, value) of each active feature.
    pub fn entries(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.index[..self.len]
            .iter()
            .zip(&self.value[..self.len])
            .map(|(&i, &v)| (usize::from(i), v))
    }

    /// The dot product with a weight vector of the basis's length (`f64`, or a Thompson
    /// member's `f32`).
    pub fn dot<W: Copy + Into<f64>>(&self, weights: &[W]) -> f64 {
        self.entries()
            .map(|(i, v)| weights.get(i).map_or(0.0, |w| (*w).into() * v))
            .sum()
    }

    fn push(&mut self, index: usize, value: f64) {
        if self.len < MAX_ACTIVE {
            self.index[self.len] = u16::try_from(index).unwrap_or(u16::MAX);
            self.value[self.len] = value;
            self.len += 1;
        }
    }
}

/// A normalised context with its rows on both bases computed once, for scoring many models
/// on it (the cross-user evaluation scores every user's model on every demonstration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prepared {
    /// The normalised context.
    pub x: [f64; N_FEATURES],
    additive: Row,
    grid: Row,
}

impl Prepared {
    /// `x` and its rows.
    pub fn new(x: [f64; N_FEATURES]) -> Self {
        Self {
            additive: Basis::Additive.row(&x),
            grid: Basis::Grid.row(&x),
            x,
        }
    }

    /// Its row on `basis`: the same as `basis.row(&self.x)`.
    pub fn row(&self, basis: Basis) -> &Row {
        match basis {
            Basis::Additive => &self.additive,
            Basis::Grid => &self.grid,
        }
    }
}

/// The knot interval `x` falls in (clamped to 0–1) and its position in it, 0–1.
fn locate(x: f64, knots: usize) -> (usize, f64) {
    let scaled = x.clamp(0.0, 1.0) * (knots - 1) as f64;
    let interval = (scaled.floor() as usize).min(knots - 2);
    (interval, scaled - interval as f64)
}

impl Basis {
    /// Number of weights.
    pub const fn len(self) -> usize {
        match self {
            Self::Additive => ADDITIVE_KNOTS[0] + ADDITIVE_KNOTS[1] + ADDITIVE_KNOTS[2],
            Self::Grid => GRID_KNOTS[0] * GRID_KNOTS[1] * GRID_KNOTS[2],
        }
    }

    /// Never empty; for clippy's `len_without_is_empty`.
    pub const fn is_empty(self) -> bool {
        false
    }

    /// The active features of a normalised context.
    pub fn row(self, x: &[f64; N_FEATURES]) -> Row {
        let mut row = Row {
            index: [0; MAX_ACTIVE],
            value: [0.0; MAX_ACTIVE],
            len: 0,
        };
        match self {
            Self::Additive => {
                let mut offset = 0;
                for (xi, knots) in x.iter().zip(ADDITIVE_KNOTS) {
                    let (j, t) = locate(*xi, knots);
                    row.push(offset + j, 1.0 - t);
                    row.push(offset + j + 1, t);
                    offset += knots;
                }
            }
            Self::Grid => {
                let located: [(usize, f64); N_FEATURES] =
                    std::array::from_fn(|a| locate(x[a], GRID_KNOTS[a]));
                for corner in 0..MAX_ACTIVE {
                    let mut index = 0;
                    let mut value = 1.0;
                    for (a, &(j, t)) in located.iter().enumerate() {
                        let upper = corner >> a & 1 == 1;
                        index = index * GRID_KNOTS[a] + j + usize::from(upper);
                        value *= if upper { t } else { 1.0 - t };
                    }
                    row.push(index, value);
                }
            }
        }
        row
    }

    /// The roughness penalty Σ (second differences of neighbouring knot values)², as a dense
    /// symmetric `len × len` matrix P with the penalty wᵀPw. Its null space is the functions
    /// linear along each feature, so the strongest regularisation leaves a linear boundary,
    /// not a constant answer.
    pub fn penalty(self) -> Vec<f64> {
        let p = self.len();
        let mut matrix = vec![0.0; p * p];
        let mut add_difference = |a: usize, b: usize, c: usize| {
            // (w_a − 2 w_b + w_c)² = wᵀ d dᵀ w with d = e_a − 2 e_b + e_c.
            let d = [(a, 1.0), (b, -2.0), (c, 1.0)];
            for &(i, di) in &d {
                for &(j, dj) in &d {
                    matrix[i * p + j] += di * dj;
                }
            }
        };
        match self {
            Self::Additive => {
                let mut offset = 0;
                for knots in ADDITIVE_KNOTS {
                    for j in 0..knots - 2 {
                        add_difference(offset + j, offset + j + 1, offset + j + 2);
                    }
                    offset += knots;
                }
            }
            Self::Grid => {
                let [k0, k1, k2] = GRID_KNOTS;
                let at = |i: usize, j: usize, k: usize| (i * k1 + j) * k2 + k;
                for i in 0..k0 {
                    for j in 0..k1 {
                        for k in 0..k2 {
                            if i + 2 < k0 {
                                add_difference(at(i, j, k), at(i + 1, j, k), at(i + 2, j, k));
                            }
                            if j + 2 < k1 {
                                add_difference(at(i, j, k), at(i, j + 1, k), at(i, j + 2, k));
                            }
                            if k + 2 < k2 {
                                add_difference(at(i, j, k), at(i, j, k + 1), at(i, j, k + 2));
                            }
                        }
                    }
                }
            }
        }
        matrix
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_is_a_partition_of_unity_within_the_basis() {
        for basis in [Basis::Additive, Basis::Grid] {
            for x in [
                [0.0, 0.0, 0.0],
                [1.0, 1.0, 1.0],
                [0.3, 0.71, 0.5],
                [-3.0, 24.0, 0.999],
            ] {
                let row = basis.row(&x);
                let total: f64 = row.entries().map(|(_, v)| v).sum();
                let per_feature = if basis == Basis::Additive { 3.0 } else { 1.0 };
                assert!(
                    (total - per_feature).abs() < 1e-12,
                    "{basis:?} {x:?}: {total}"
                );
                assert!(row.entries().all(|(i, v)| i < basis.len() && v >= 0.0));
            }
        }
    }

    #[test]
    fn grid_interpolates_knot_values_exactly_at_the_knots() {
        // Weights equal to a linear function of the knot coordinates reproduce it everywhere.
        let [k0, k1, k2] = GRID_KNOTS;
        let mut w = vec![0.0; Basis::Grid.len()];
        for i in 0..k0 {
            for j in 0..k1 {
                for k in 0..k2 {
                    let (x, y, z) = (
                        i as f64 / (k0 - 1) as f64,
                        j as f64 / (k1 - 1) as f64,
                        k as f64 / (k2 - 1) as f64,
                    );
                    w[(i * k1 + j) * k2 + k] = 2.0 * x - 3.0 * y + 0.5 * z + 1.0;
                }
            }
        }
        for x in [[0.1, 0.2, 0.3], [0.9, 0.45, 0.77], [0.5, 0.5, 0.5]] {
            let expected = 2.0 * x[0] - 3.0 * x[1] + 0.5 * x[2] + 1.0;
            assert!((Basis::Grid.row(&x).dot(&w) - expected).abs() < 1e-12);
        }
    }

    #[test]
    fn the_penalty_is_zero_on_linear_functions_and_positive_on_a_kink() {
        for basis in [Basis::Additive, Basis::Grid] {
            let p = basis.len();
            let matrix = basis.penalty();
            let quadratic = |w: &[f64]| -> f64 {
                (0..p)
                    .map(|i| (0..p).map(|j| w[i] * matrix[i * p + j] * w[j]).sum::<f64>())
                    .sum()
            };
            // Knot values of a function linear in each feature.
            let linear: Vec<f64> = match basis {
                Basis::Additive => (0..p)
                    .map(|i| {
                        let (feature, j) = (i / 9, (i % 9) as f64 / 8.0);
                        [0.7, -1.3, 0.4][feature] * j + 0.2
                    })
                    .collect(),
                Basis::Grid => (0..p)
                    .map(|i| {
                        let (x, y, z) = (
                            (i / 12) as f64 / 3.0,
                            (i / 3 % 4) as f64 / 3.0,
                            (i % 3) as f64 / 2.0,
                        );
                        2.0 * x - 3.0 * y + 0.5 * z + x * y
                    })
                    .collect(),
            };
            assert!(
                quadratic(&linear).abs() < 1e-12,
                "{basis:?}: {}",
                quadratic(&linear)
            );
            let mut kink = vec![0.0; p];
            kink[1] = 1.0;
            assert!(quadratic(&kink) > 0.0, "{basis:?}");
            assert!((0..p).all(|i| (0..p).all(|j| matrix[i * p + j] == matrix[j * p + i])));
        }
    }
}

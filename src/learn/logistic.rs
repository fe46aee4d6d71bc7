//! Weighted, penalised logistic regression on sparse feature rows, fitted by Newton's method.
//!
//! Minimises L(w) = Σᵢ sᵢ·(log(1 + e^{zᵢ}) − yᵢ zᵢ) + λ/2·wᵀPw + ε/2·‖w‖², zᵢ = φᵢ·w, where
//! sᵢ are importance weights, P a roughness penalty of strength λ and ε a small ridge that
//! keeps the optimum finite when the data are separable (a perfectly consistent user). L is
//! strictly convex, so the optimum is unique and Newton's method with a backtracking line
//! search finds it in a handful of steps; no seed is involved. The system is at most 48 × 48:
//! a dense Cholesky factorisation written here is shorter than wiring a linear-algebra crate
//! to sparse rows and a custom penalty.

use super::features::Row;

/// The ridge ε.
const RIDGE: f64 = 1e-2;
/// Newton steps at most.
const MAX_ITERATIONS: u32 = 50;
/// Converged when half the Newton decrement gᵀH⁻¹g is below this (per unit of total weight).
const TOLERANCE: f64 = 1e-10;

/// One fitting problem.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// Feature rows.
    pub rows: &'a [Row],
    /// 1 for lane_change, 0 for lane_keep.
    pub labels: &'a [f64],
    /// Importance weights sᵢ.
    pub weights: &'a [f64],
    /// The dense `dim × dim` penalty P.
    pub penalty: &'a [f64],
    /// Number of weights.
    pub dim: usize,
}

/// A fit's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The weights at the optimum.
    pub weights: Vec<f64>,
    /// Newton steps taken.
    pub iterations: u32,
    /// Whether the tolerance was met before [`MAX_ITERATIONS`].
    pub converged: bool,
    /// L at the weights.
    pub loss: f64,
}

/// log(1 + eᶻ) without overflow.
fn softplus(z: f64) -> f64 {
    if z > 0.0 {
        z + (-z).exp().ln_1p()
    } else {
        z.exp().ln_1p()
    }
}

/// The logistic function.
pub fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

impl Problem<'_> {
    fn penalty_terms(&self, w: &[f64], strength: f64) -> (f64, Vec<f64>) {
        let p = self.dim;
        let mut pw = vec![0.0; p];
        for (i, out) in pw.iter_mut().enumerate() {
            let row = &self.penalty[i * p..(i + 1) * p];
            *out = row.iter().zip(w).map(|(a, b)| a * b).sum::<f64>();
        }
        let quadratic: f64 = pw.iter().zip(w).map(|(a, b)| a * b).sum();
        let norm: f64 = w.iter().map(|v| v * v).sum();
        let value = 0.5 * strength * quadratic + 0.5 * RIDGE * norm;
        let gradient = pw
            .iter()
            .zip(w)
            .map(|(pw, w)| strength * pw + RIDGE * w)
            .collect();
        (value, gradient)
    }

    /// L(w).
    pub fn loss(&self, w: &[f64], strength: f64) -> f64 {
        let data: f64 = self
            .rows
            .iter()
            .zip(self.labels)
            .zip(self.weights)
            .map(|((row, y), s)| {
                let z = row.dot(w);
                s * (softplus(z) - y * z)
            })
            .sum();
        data + self.penalty_terms(w, strength).0
    }

    /// ∇L(w).
    pub fn gradient(&self, w: &[f64], strength: f64) -> Vec<f64> {
        let mut g = self.penalty_terms(w, strength).1;
        for ((row, y), s) in self.rows.iter().zip(self.labels).zip(self.weights) {
            let residual = s * (sigmoid(row.dot(w)) - y);
            for (i, v) in row.entries() {
                g[i] += residual * v;
            }
        }
        g
    }

    /// ∇L(w) and the lower triangle of the Hessian (row-major `dim × dim`), in one pass
    /// over the rows.
    fn derivatives(&self, w: &[f64], strength: f64) -> (Vec<f64>, Vec<f64>) {
        let p = self.dim;
        let mut g = self.penalty_terms(w, strength).1;
        let mut h: Vec<f64> = self.penalty.iter().map(|v| strength * v).collect();
        for i in 0..p {
            h[i * p + i] += RIDGE;
        }
        for ((row, y), s) in self.rows.iter().zip(self.labels).zip(self.weights) {
            let mu = sigmoid(row.dot(w));
            let residual = s * (mu - y);
            let curvature = s * mu * (1.0 - mu);
            for (i, vi) in row.entries() {
                g[i] += residual * vi;
                for (j, vj) in row.entries() {
                    if j <= i {
                        h[i * p + j] += curvature * vi * vj;
                    }
                }
            }
        }
        (g, h)
    }

    /// Newton's method from `start` (a warm start, or zeros).
    pub fn fit(&self, strength: f64, start: &[f64]) -> Fit {
        let scale = self.weights.iter().sum::<f64>().max(1.0);
        let mut w = start.to_vec();
        let mut loss = self.loss(&w, strength);
        let mut iterations = 0;
        let mut converged = false;
        while iterations < MAX_ITERATIONS {
            let (g, mut h) = self.derivatives(&w, strength);
            let Some(step) = solve_cholesky(&mut h, self.dim, &g) else {
                break;
            };
            let decrement: f64 = g.iter().zip(&step).map(|(a, b)| a * b).sum();
            iterations += 1;
            if decrement / 2.0 < TOLERANCE * scale {
                converged = true;
                break;
            }
            // Backtracking (Armijo) along the Newton direction.
            let mut t = 1.0;
            let mut accepted = false;
            for _ in 0..40 {
                let trial: Vec<f64> = w.iter().zip(&step).map(|(w, d)| w - t * d).collect();
                let trial_loss = self.loss(&trial, strength);
                if trial_loss <= loss - 1e-4 * t * decrement {
                    w = trial;
                    loss = trial_loss;
                    accepted = true;
                    break;
                }
                t /= 2.0;
            }
            if !accepted {
                // No progress is possible at this precision: w is the optimum to rounding.
                converged = true;
                break;
            }
        }
        Fit {
            weights: w,
            iterations,
            converged,
            loss,
        }
    }
}

/// Solves H x = b for a symmetric positive definite H given by its lower triangle, which is
/// overwritten by its Cholesky factor; `None` when H is not positive definite.
fn solve_cholesky(h: &mut [f64], p: usize, b: &[f64]) -> Option<Vec<f64>> {
    // Row slices rather than indices in the inner products: no bounds check per term.
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    for j in 0..p {
        let row_j = j * p;
        let d = h[row_j + j] - dot(&h[row_j..row_j + j], &h[row_j..row_j + j]);
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let d = d.sqrt();
        let inverse = 1.0 / d;
        h[row_j + j] = d;
        for i in j + 1..p {
            let row_i = i * p;
            let s = h[row_i + j] - dot(&h[row_i..row_i + j], &h[row_j..row_j + j]);
            h[row_i + j] = s * inverse;
        }
    }
    // L y = b, then Lᵀ x = y.
    let mut x = b.to_vec();
    for i in 0..p {
        let mut s = x[i];
        for k in 0..i {
            s -= h[i * p + k] * x[k];
        }
        x[i] = s / h[i * p + i];
    }
    for i in (0..p).rev() {
        let mut s = x[i];
        for k in i + 1..p {
            s -= h[k * p + i] * x[k];
        }
        x[i] = s / h[i * p + i];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::features::Basis;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    struct Data {
        rows: Vec<Row>,
        labels: Vec<f64>,
        weights: Vec<f64>,
        penalty: Vec<f64>,
        dim: usize,
    }

    impl Data {
        fn problem(&self) -> Problem<'_> {
            Problem {
                rows: &self.rows,
                labels: &self.labels,
                weights: &self.weights,
                penalty: &self.penalty,
                dim: self.dim,
            }
        }
    }

    /// Random contexts labelled by a conjunction rule with some noise, random weights.
    fn data(basis: Basis, n: usize, seed: u64) -> Data {
        labelled(basis, n, seed, |x, rng| {
            (x[0] < 0.6 && x[1] > 0.4) != rng.random_bool(0.1)
        })
    }

    fn labelled(
        basis: Basis,
        n: usize,
        seed: u64,
        rule: impl Fn(&[f64; 3], &mut ChaCha8Rng) -> bool,
    ) -> Data {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rows = Vec::new();
        let mut labels = Vec::new();
        let mut weights = Vec::new();
        for _ in 0..n {
            let x = [
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
            ];
            let label = rule(&x, &mut rng);
            rows.push(basis.row(&x));
            labels.push(if label { 1.0 } else { 0.0 });
            weights.push(rng.random_range(0.5..2.0));
        }
        Data {
            rows,
            labels,
            weights,
            penalty: basis.penalty(),
            dim: basis.len(),
        }
    }

    #[test]
    fn gradient_matches_central_finite_differences() {
        for basis in [Basis::Additive, Basis::Grid] {
            let d = data(basis, 60, 5);
            let problem = d.problem();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let w: Vec<f64> = (0..d.dim).map(|_| rng.random_range(-2.0..2.0)).collect();
            let analytic = problem.gradient(&w, 0.7);
            for i in 0..d.dim {
                let h = 1e-5;
                let mut plus = w.clone();
                plus[i] += h;
                let mut minus = w.clone();
                minus[i] -= h;
                let numeric = (problem.loss(&plus, 0.7) - problem.loss(&minus, 0.7)) / (2.0 * h);
                assert!(
                    (numeric - analytic[i]).abs() < 1e-6 * (1.0 + numeric.abs()),
                    "{basis:?} weight {i}: numeric {numeric} analytic {}",
                    analytic[i]
                );
            }
        }
    }

    /// The Newton optimum is the one plain gradient descent reaches after many small steps.
    #[test]
    fn newton_reaches_the_optimum_gradient_descent_finds() {
        let d = data(Basis::Additive, 80, 9);
        let problem = d.problem();
        let fit = problem.fit(1.0, &vec![0.0; d.dim]);
        assert!(fit.converged, "{} iterations", fit.iterations);
        let gradient_norm = problem
            .gradient(&fit.weights, 1.0)
            .iter()
            .fold(0.0f64, |m, g| m.max(g.abs()));
        assert!(
            gradient_norm < 1e-6,
            "gradient {gradient_norm} at the optimum"
        );

        let mut w = vec![0.0; d.dim];
        for _ in 0..200_000 {
            let g = problem.gradient(&w, 1.0);
            for (w, g) in w.iter_mut().zip(&g) {
                *w -= 0.01 * g;
            }
        }
        for (a, b) in fit.weights.iter().zip(&w) {
            assert!((a - b).abs() < 1e-4, "newton {a} vs descent {b}");
        }
        assert!(problem.loss(&fit.weights, 1.0) <= problem.loss(&w, 1.0) + 1e-12);
    }

    #[test]
    fn separable_data_give_finite_weights_and_a_perfect_fit() {
        // A noiseless threshold on the front gap between two knots, with a margin: separable.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut d = labelled(Basis::Grid, 0, 3, |_, _| false);
        while d.rows.len() < 100 {
            let x: [f64; 3] = [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0), 0.5];
            if (x[0] - 0.5).abs() > 0.05 {
                d.rows.push(Basis::Grid.row(&x));
                d.labels.push(if x[0] < 0.5 { 1.0 } else { 0.0 });
                d.weights.push(1.0);
            }
        }
        let problem = d.problem();
        let fit = problem.fit(0.1, &vec![0.0; d.dim]);
        assert!(fit.weights.iter().all(|w| w.is_finite()));
        let correct = d
            .rows
            .iter()
            .zip(&d.labels)
            .filter(|(r, y)| (r.dot(&fit.weights) > 0.0) == (**y == 1.0))
            .count();
        assert_eq!(correct, d.rows.len());
    }

    #[test]
    fn a_fit_is_the_same_bit_for_bit_from_the_same_start() {
        let d = data(Basis::Grid, 120, 4);
        let a = d.problem().fit(3.0, &vec![0.0; d.dim]);
        let b = d.problem().fit(3.0, &vec![0.0; d.dim]);
        assert_eq!(a, b);
    }

    #[test]
    fn cholesky_solves_a_small_system() {
        // H = [[4, 2], [2, 3]] (lower triangle given), b = [2, 1] → x = [0.5, 0].
        let mut h = vec![4.0, 0.0, 2.0, 3.0];
        let x = solve_cholesky(&mut h, 2, &[2.0, 1.0]).unwrap();
        assert!((x[0] - 0.5).abs() < 1e-15 && x[1].abs() < 1e-15, "{x:?}");
        let mut singular = vec![1.0, 0.0, 1.0, 1.0];
        assert!(solve_cholesky(&mut singular, 2, &[1.0, 1.0]).is_none());
    }
}

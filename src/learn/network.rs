//! The policy network of the paper: 3 inputs → 4 linear hidden units → 2 sigmoid outputs.
//!
//! Output a estimates the probability of positive feedback for arm a. Parameters live in
//! fixed-size arrays so the forward pass and the gradient compile to straight-line arithmetic.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::logistic::sigmoid;
use crate::domain::action::Action;
use crate::domain::context::{Context, N_FEATURES};

/// Units in the hidden layer (no activation).
pub const HIDDEN: usize = 4;
/// Output units, one per arm.
pub const ARMS: usize = 2;
/// Version of the serialised form; bumped when the layout changes.
pub const FORMAT_VERSION: u32 = 1;

/// The trainable parameters θ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Stored", into = "Stored")]
pub struct Policy {
    w1: [[f64; N_FEATURES]; HIDDEN],
    b1: [f64; HIDDEN],
    w2: [[f64; HIDDEN]; ARMS],
    b2: [f64; ARMS],
}

/// The network's two outputs for one context.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scores {
    /// Estimated probability of positive feedback for a lane change.
    pub lane_change: f64,
    /// Estimated probability of positive feedback for keeping the lane.
    pub lane_keep: f64,
}

impl Scores {
    /// The arm with the higher output; a tie goes to `lane_keep`.
    pub fn decision(&self) -> Action {
        if self.lane_change > self.lane_keep {
            Action::LaneChange
        } else {
            Action::LaneKeep
        }
    }
}

/// ∂J/∂θ, laid out like [`Policy`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gradient {
    w1: [[f64; N_FEATURES]; HIDDEN],
    b1: [f64; HIDDEN],
    w2: [[f64; HIDDEN]; ARMS],
    b2: [f64; ARMS],
}

/// One training example as the network sees it: normalised input, arm and reward value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Normalised context.
    pub x: [f64; N_FEATURES],
    /// Index of the arm pulled.
    pub arm: usize,
    /// r ∈ {−1, 1}.
    pub reward: f64,
}

impl Policy {
    /// Seeded initial weights: uniform in ±1/√fan_in for each layer, biases zero.
    pub fn init<R: Rng + ?Sized>(rng: &mut R) -> Self {
        let mut p = Self {
            w1: [[0.0; N_FEATURES]; HIDDEN],
            b1: [0.0; HIDDEN],
            w2: [[0.0; HIDDEN]; ARMS],
            b2: [0.0; ARMS],
        };
        let s1 = 1.0 / (N_FEATURES as f64).sqrt();
        for w in p.w1.iter_mut().flatten() {
            *w = rng.random_range(-s1..s1);
        }
        let s2 = 1.0 / (HIDDEN as f64).sqrt();
        for w in p.w2.iter_mut().flatten() {
            *w = rng.random_range(-s2..s2);
        }
        p
    }

    fn hidden(&self, x: &[f64; N_FEATURES]) -> [f64; HIDDEN] {
        let mut h = self.b1;
        for (hk, row) in h.iter_mut().zip(&self.w1) {
            for (w, xi) in row.iter().zip(x) {
                *hk += w * xi;
            }
        }
        h
    }

    fn logit(&self, h: &[f64; HIDDEN], arm: usize) -> f64 {
        let mut z = self.b2[arm];
        for (w, hk) in self.w2[arm].iter().zip(h) {
            z += w * hk;
        }
        z
    }

    /// Both outputs for a normalised input.
    pub fn forward(&self, x: &[f64; N_FEATURES]) -> [f64; ARMS] {
        let h = self.hidden(x);
        [sigmoid(self.logit(&h, 0)), sigmoid(self.logit(&h, 1))]
    }

    /// Both outputs for a context.
    pub fn scores(&self, context: &Context) -> Scores {
        let [lane_change, lane_keep] = self.forward(&context.normalised());
        Scores {
            lane_change,
            lane_keep,
        }
    }

    /// The probability that `lane_change` is the wanted action: the mean of the
    /// `lane_change` output and the `lane_keep` output's complement (a consistent user agrees
    /// with exactly one arm).
    pub fn preference_normalised(&self, x: &[f64; N_FEATURES]) -> f64 {
        let [lane_change, lane_keep] = self.forward(x);
        (lane_change + 1.0 - lane_keep) / 2.0
    }

    /// The decision for a normalised input (higher output wins, a tie goes to `lane_keep`).
    ///
    /// The sigmoid is monotone, so a lane-change logit at or below the lane-keep one loses
    /// without evaluating either output: the same answer as comparing the outputs, at half the
    /// `exp` calls of the trainer's validation pass, its costliest part. Above it, the outputs
    /// are compared, since two logits can round to the same output.
    pub fn decide_normalised(&self, x: &[f64; N_FEATURES]) -> Action {
        let h = self.hidden(x);
        let (z_change, z_keep) = (self.logit(&h, 0), self.logit(&h, 1));
        if z_change > z_keep && sigmoid(z_change) > sigmoid(z_keep) {
            Action::LaneChange
        } else {
            Action::LaneKeep
        }
    }

    /// The decision for a context.
    pub fn decide(&self, context: &Context) -> Action {
        self.decide_normalised(&context.normalised())
    }

    /// The batch objective without ρ: mean of π(a|x)·r.
    pub fn objective(&self, batch: &[Sample]) -> f64 {
        if batch.is_empty() {
            return 0.0;
        }
        let total: f64 = batch
            .iter()
            .map(|s| self.forward(&s.x)[s.arm] * s.reward)
            .sum();
        total / batch.len() as f64
    }

    /// ∂/∂θ of [`Policy::objective`]. Only the pulled arm's output enters J, so only its
    /// output row receives gradient for each sample.
    #[expect(
        clippy::needless_range_loop,
        reason = "index loops over fixed sizes let the compiler unroll this hot loop"
    )]
    pub fn gradient(&self, batch: &[Sample]) -> Gradient {
        let mut g = Gradient::default();
        if batch.is_empty() {
            return g;
        }
        let scale = 1.0 / batch.len() as f64;
        for s in batch {
            let h = self.hidden(&s.x);
            let y = sigmoid(self.logit(&h, s.arm));
            let dz = s.reward * y * (1.0 - y) * scale;
            let a = s.arm;
            g.b2[a] += dz;
            for k in 0..HIDDEN {
                g.w2[a][k] += dz * h[k];
                let dh = dz * self.w2[a][k];
                g.b1[k] += dh;
                for i in 0..N_FEATURES {
                    g.w1[k][i] += dh * s.x[i];
                }
            }
        }
        g
    }

    /// θ ← θ + rate · g (ascent).
    pub fn ascend(&mut self, g: &Gradient, rate: f64) {
        fn add<const N: usize>(p: &mut [f64; N], d: &[f64; N], rate: f64) {
            for (p, d) in p.iter_mut().zip(d) {
                *p += rate * d;
            }
        }
        for (p, d) in self.w1.iter_mut().zip(&g.w1) {
            add(p, d, rate);
        }
        add(&mut self.b1, &g.b1, rate);
        for (p, d) in self.w2.iter_mut().zip(&g.w2) {
            add(p, d, rate);
        }
        add(&mut self.b2, &g.b2, rate);
    }

    /// θ ← (1 − rate·λ) θ: one step of an L2 penalty −λ/2·‖θ‖².
    pub fn decay(&mut self, rate: f64, strength: f64) {
        let keep = 1.0 - rate * strength;
        self.params_mut().for_each(|p| *p *= keep);
    }

    fn params_mut(&mut self) -> impl Iterator<Item = &mut f64> {
        self.w1
            .iter_mut()
            .flatten()
            .chain(self.b1.iter_mut())
            .chain(self.w2.iter_mut().flatten())
            .chain(self.b2.iter_mut())
    }

    /// All parameters in a fixed order (w1 row-major, b1, w2 row-major, b2).
    pub fn to_vec(&self) -> Vec<f64> {
        self.w1
            .iter()
            .flatten()
            .chain(&self.b1)
            .chain(self.w2.iter().flatten())
            .chain(&self.b2)
            .copied()
            .collect()
    }

    /// Parameters from [`Policy::to_vec`]'s order; `None` on a wrong length or a non-finite value.
    pub fn from_slice(values: &[f64]) -> Option<Self> {
        let mut p = Self {
            w1: [[0.0; N_FEATURES]; HIDDEN],
            b1: [0.0; HIDDEN],
            w2: [[0.0; HIDDEN]; ARMS],
            b2: [0.0; ARMS],
        };
        if values.len() != Self::PARAMS || values.iter().any(|v| !v.is_finite()) {
            return None;
        }
        p.params_mut().zip(values).for_each(|(p, v)| *p = *v);
        Some(p)
    }

    /// Number of trainable parameters.
    pub const PARAMS: usize = HIDDEN * N_FEATURES + HIDDEN + ARMS * HIDDEN + ARMS;
}

impl Gradient {
    /// All components in [`Policy::to_vec`]'s order.
    pub fn to_vec(&self) -> Vec<f64> {
        self.w1
            .iter()
            .flatten()
            .chain(&self.b1)
            .chain(self.w2.iter().flatten())
            .chain(&self.b2)
            .copied()
            .collect()
    }
}

/// The serialised form: a format version and the flat parameter list.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stored {
    format: u32,
    params: Vec<f64>,
}

impl From<Policy> for Stored {
    fn from(p: Policy) -> Self {
        Stored {
            format: FORMAT_VERSION,
            params: p.to_vec(),
        }
    }
}

impl TryFrom<Stored> for Policy {
    type Error = String;
    fn try_from(s: Stored) -> Result<Self, String> {
        if s.format != FORMAT_VERSION {
            return Err(format!(
                "policy format {} is not supported (expected {FORMAT_VERSION})",
                s.format
            ));
        }
        Policy::from_slice(&s.params).ok_or_else(|| {
            format!(
                "policy needs {} finite parameters, got {}",
                Policy::PARAMS,
                s.params.len()
            )
        })
    }
}

#[cfg(test)]
mod tests;

//! Off-policy evaluation (`docs/learning.md`, "Off-policy estimates"): how often a user would
//! agree with a policy's decisions, estimated from the decisions logged under another policy,
//! weighted by the inverse of their logged propensities.
//!
//! For logged decision i with propensity pᵢ of the arm taken, the target policy's probability
//! πᵢ of that arm and the user's agreement yᵢ ∈ {0, 1}, the weight is wᵢ = πᵢ / pᵢ; IPS is
//! Σ wᵢyᵢ / n, SNIPS (self-normalised) Σ wᵢyᵢ / Σ wᵢ. SNIPS's 95 % interval is the normal one
//! with the delta method's standard error, √Σ wᵢ²(yᵢ − V̂)² / Σ wᵢ, clipped to [0, 1].

use serde::{Deserialize, Serialize};

use super::Feedback;
use super::model::Model;
use crate::domain::action::{Action, Reward};

/// One logged decision as an estimate sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Logged {
    /// The target policy's probability of the arm the logging policy took.
    pub target: f64,
    /// The logging policy's probability of that arm (known, above 0).
    pub propensity: f64,
    /// Whether the user agreed with it.
    pub agreed: bool,
}

/// A policy's estimated share of decisions the user agrees with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Estimate {
    /// Logged decisions with a known propensity it was estimated on.
    pub events: u32,
    /// Inverse propensity scoring.
    pub ips: f64,
    /// Self-normalised IPS.
    pub snips: f64,
    /// Lower end of SNIPS's 95 % interval (normal, delta-method standard error).
    pub snips_low: f64,
    /// Upper end of that interval.
    pub snips_high: f64,
}

/// Beside the candidates' own estimates (each fold's events scored by a fit that did not see
/// them): the same for the coin and for the model published before this training.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OffPolicyReport {
    /// The chosen candidate's own (cross-fitted) estimate.
    #[serde(default)]
    pub chosen: Option<Estimate>,
    /// The uniform policy (propensity ½ for either arm).
    pub uniform: Option<Estimate>,
    /// The published model on the span's events it was not trained on (those stored after
    /// its training span); `None` before there are any.
    pub active: Option<Estimate>,
}

/// A logged decision of the user's, if its propensity is known, with the probability
/// `target` gives its arm.
fn logged(f: &Feedback, target: impl Fn(&Feedback) -> f64) -> Option<Logged> {
    f.propensity.map(|propensity| Logged {
        target: target(f),
        propensity,
        agreed: f.reward == Reward::Agree,
    })
}

/// The estimate for a deterministic policy that chose `arm` for each logged event.
pub fn of_arms<'a>(decided: impl IntoIterator<Item = (&'a Feedback, Action)>) -> Option<Estimate> {
    estimate(
        decided
            .into_iter()
            .filter_map(|(f, arm)| logged(f, |f| f64::from(u8::from(arm == f.action)))),
    )
}

/// The estimate for the coin.
pub fn of_uniform<'a>(events: impl IntoIterator<Item = &'a Feedback>) -> Option<Estimate> {
    estimate(events.into_iter().filter_map(|f| logged(f, |_| 0.5)))
}

/// The estimate for `model` on `events`.
pub fn of_model<'a>(
    model: &Model,
    events: impl IntoIterator<Item = &'a Feedback>,
) -> Option<Estimate> {
    of_arms(events.into_iter().map(|f| (f, model.decide(&f.context))))
}

/// The normal quantile of a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;

/// The estimate over `logged`; `None` without a logged decision, or when the target policy
/// never takes a logged arm (SNIPS is then undefined).
pub fn estimate(logged: impl IntoIterator<Item = Logged>) -> Option<Estimate> {
    let terms: Vec<(f64, f64)> = logged
        .into_iter()
        .filter(|l| l.propensity > 0.0 && l.propensity.is_finite())
        .map(|l| (l.target / l.propensity, f64::from(u8::from(l.agreed))))
        .collect();
    let n = terms.len();
    let weight: f64 = terms.iter().map(|(w, _)| w).sum();
    if n == 0 || weight <= 0.0 {
        return None;
    }
    let weighted: f64 = terms.iter().map(|(w, y)| w * y).sum();
    let snips = weighted / weight;
    let spread: f64 = terms.iter().map(|(w, y)| (w * (y - snips)).powi(2)).sum();
    let se = spread.sqrt() / weight;
    Some(Estimate {
        events: u32::try_from(n).unwrap_or(u32::MAX),
        ips: weighted / n as f64,
        snips,
        snips_low: (snips - Z95 * se).max(0.0),
        snips_high: (snips + Z95 * se).min(1.0),
    })
}

#[cfg(test)]
mod tests {
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// Logs `n` decisions by a policy that takes arm 1 with probability `q`, for a user who
    /// agrees with arm 1 with probability 0.8 and arm 0 with 0.3; the target always takes
    /// arm 1, so its true value is 0.8.
    fn logged(n: usize, q: f64, rng: &mut ChaCha8Rng) -> Vec<Logged> {
        (0..n)
            .map(|_| {
                let arm1 = rng.random_bool(q);
                let agreed = rng.random_bool(if arm1 { 0.8 } else { 0.3 });
                Logged {
                    target: f64::from(u8::from(arm1)),
                    propensity: if arm1 { q } else { 1.0 - q },
                    agreed,
                }
            })
            .collect()
    }

    #[test]
    fn both_estimates_find_a_known_value_and_the_interval_covers_it_about_95_percent() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let big = estimate(logged(200_000, 0.3, &mut rng)).unwrap();
        assert!((big.ips - 0.8).abs() < 0.01, "{big:?}");
        assert!((big.snips - 0.8).abs() < 0.01, "{big:?}");
        let runs = 2000;
        let covered = (0..runs)
            .filter(|_| {
                let e = estimate(logged(200, 0.3, &mut rng)).unwrap();
                e.snips_low <= 0.8 && 0.8 <= e.snips_high
            })
            .count();
        let share = covered as f64 / runs as f64;
        assert!((0.92..=0.975).contains(&share), "covered {share}");
    }

    #[test]
    fn the_logging_policy_itself_is_estimated_by_its_plain_agreement_rate() {
        // Target = logger: every weight is 1, so both estimates are the agreement rate.
        let logged: Vec<Logged> = [(true, 0.5), (false, 0.5), (true, 0.5), (true, 0.5)]
            .iter()
            .map(|&(agreed, p)| Logged {
                target: p,
                propensity: p,
                agreed,
            })
            .collect();
        let e = estimate(logged).unwrap();
        assert_eq!((e.events, e.ips, e.snips), (4, 0.75, 0.75));
        assert!(e.snips_low < 0.75 && e.snips_high <= 1.0);
    }

    #[test]
    fn nothing_logged_or_never_matched_has_no_estimate() {
        assert_eq!(estimate(Vec::new()), None);
        let unmatched = Logged {
            target: 0.0,
            propensity: 0.5,
            agreed: true,
        };
        assert_eq!(estimate([unmatched]), None);
        let unknown = Logged {
            target: 1.0,
            propensity: 0.0,
            agreed: true,
        };
        assert_eq!(estimate([unknown]), None);
    }
}

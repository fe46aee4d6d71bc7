//! The population model as a prior for the personal one (`docs/learning.md`, "The
//! population prior").
//!
//! The winner's held-out preferences are blended with the population model's, the
//! population counting as k events: weight n / (n + k) for a fit on n events. k is chosen by
//! the same held-out answers (the best accuracy; a tie goes to the larger k, the simpler
//! model), so a sparse user leans on the population and a user with many consistent events
//! on their own model. The chosen blend freezes a copy of the population model into the
//! personal one, so the user's decisions change only when their own model does.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::HeldOut;
use crate::learn::Feedback;
use crate::learn::model::{Blend, Model, blend, preferred};

/// How many events the population model may count for, smallest first (0: no prior).
pub const PRIOR_EVENTS: [f64; 5] = [0.0, 5.0, 20.0, 80.0, 320.0];

/// The population model offered as a prior.
#[derive(Debug, Clone, PartialEq)]
pub struct Prior {
    /// Its parameters.
    pub model: Model,
    /// Its version.
    pub version: i64,
}

/// What the prior did, as the model endpoint shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PriorRecord {
    /// The population version blended in.
    pub population_version: i64,
    /// Events the population counts for (0: the personal model alone).
    pub events: f64,
    /// The personal model's share of the published preference, n / (n + events).
    pub weight: f64,
    /// Every k tried, with its held-out accuracy.
    pub candidates: Vec<PriorCandidate>,
}

/// One prior strength and its held-out accuracy.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PriorCandidate {
    /// Events the population counts for.
    pub events: f64,
    /// Held-out accuracy of the blend.
    pub cv_accuracy: f64,
}

/// Chooses the prior's strength from the winner's held-out answers: the record and the
/// blend's held-out accuracy.
pub(super) fn choose(
    held_out: &[HeldOut],
    events: &[(String, Feedback)],
    prior: &Prior,
) -> Option<(PriorRecord, f64)> {
    if held_out.is_empty() || matches!(prior.model.greedy(), Model::Blend(_)) {
        return None;
    }
    let population: Vec<f64> = held_out
        .iter()
        .map(|h| {
            let x = events[h.event].1.context.normalised();
            prior.model.preference_normalised(&x)
        })
        .collect();
    let candidates: Vec<PriorCandidate> = PRIOR_EVENTS
        .iter()
        .map(|&k| {
            let correct = held_out
                .iter()
                .zip(&population)
                .filter(|(h, q)| {
                    if k == 0.0 {
                        return h.correct;
                    }
                    let n = h.trained_on as f64;
                    let wanted = events[h.event].1.implied_action();
                    preferred(blend(n / (n + k), h.preference, **q)) == wanted
                })
                .count();
            PriorCandidate {
                events: k,
                cv_accuracy: correct as f64 / held_out.len() as f64,
            }
        })
        .collect();
    let best = candidates
        .iter()
        .fold(None, |best: Option<&PriorCandidate>, c| match best {
            Some(b) if b.cv_accuracy > c.cv_accuracy => Some(b),
            _ => Some(c),
        })?;
    let n = events.len() as f64;
    Some((
        PriorRecord {
            population_version: prior.version,
            events: best.events,
            weight: n / (n + best.events),
            candidates: candidates.clone(),
        },
        best.cv_accuracy,
    ))
}

/// The published model: the personal one blended with the prior, or alone when the prior
/// counts for nothing.
pub(super) fn apply(personal: Model, record: &PriorRecord, prior: &Prior) -> Model {
    if record.events == 0.0 {
        return personal;
    }
    Model::Blend(Arc::new(Blend {
        personal,
        population: prior.model.greedy().clone(),
        population_version: prior.version,
        weight: record.weight,
    }))
}

//! The consistency gate (`docs/gate.md`): whether a user's candidate model may be published.
//!
//! The steps run in order and the first failure is the verdict; later steps are skipped. In
//! particular the trainer is only called once the data has passed steps 1 and 2.

use serde::{Deserialize, Serialize};

use super::consistency::Consistency;
use super::learner::{Fitted, LearnerName};
use super::selection::SelectionMethod;
use super::trainer::TrainError;

/// The gate's thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateSettings {
    /// Feedback events needed before anything is judged (20).
    pub min_events: u64,
    /// Same-context pairs needed before consistency is judged (10).
    pub min_pairs: u64,
    /// Consistency ratio needed to train at all (0.6).
    pub min_consistency: f64,
    /// Candidate validation accuracy needed to publish (0.7).
    pub min_validation_accuracy: f64,
    /// Step 4, the promotion check: a candidate whose off-policy interval lies wholly below
    /// the published model's estimate is not published (on, `snips`; off for the paper).
    #[serde(default)]
    pub promotion_check: bool,
}

impl Default for GateSettings {
    fn default() -> Self {
        Self {
            min_events: 20,
            min_pairs: 10,
            min_consistency: 0.6,
            min_validation_accuracy: 0.7,
            promotion_check: true,
        }
    }
}

/// Logged decisions with known propensities a user needs before step 4 judges.
pub const MIN_LOGGED_FOR_PROMOTION: u32 = 50;

/// Step 4, after a candidate passed step 3 and its report holds the published model's
/// off-policy estimate: a candidate whose SNIPS interval lies wholly below that estimate is
/// recorded with the reason and not published. Skipped, and the verdict says why, before a
/// published model or with fewer than [`MIN_LOGGED_FOR_PROMOTION`] logged decisions.
pub fn check_promotion(outcome: &mut GateOutcome, settings: &GateSettings) {
    let Some(candidate) = &outcome.candidate else {
        return;
    };
    if !settings.promotion_check || outcome.verdict != Verdict::Passed {
        return;
    }
    let report = candidate.report.off_policy.unwrap_or_default();
    let logged = report.chosen.map_or(0, |e| e.events);
    let reason = match (report.chosen, report.active) {
        (_, None) => "promotion check skipped: no published model to compare with".to_string(),
        (Some(chosen), Some(active)) if logged >= MIN_LOGGED_FOR_PROMOTION => {
            let below = chosen.snips_high < active.snips;
            if below {
                outcome.verdict = Verdict::Gated;
            }
            format!(
                "candidate SNIPS {:.3} [{:.3}, {:.3}] {} the published model's {:.3} on {logged} logged decisions",
                chosen.snips,
                chosen.snips_low,
                chosen.snips_high,
                if below { "lies below" } else { "reaches" },
                active.snips
            )
        }
        _ => format!(
            "promotion check skipped: {logged} logged decisions with known propensities (needs {MIN_LOGGED_FOR_PROMOTION})"
        ),
    };
    outcome.reasons.push(reason);
}

/// The gate's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Not enough data yet (step 1).
    Collecting,
    /// Inconsistent feedback (step 2) or a candidate that validated poorly (step 3).
    Gated,
    /// The candidate may be published.
    Passed,
}

/// A verdict with a reason for every step that was evaluated, and the candidate if trained.
#[derive(Debug, Clone, PartialEq)]
pub struct GateOutcome {
    /// The verdict.
    pub verdict: Verdict,
    /// One line per evaluated step, in order; the last one explains a failure.
    pub reasons: Vec<String>,
    /// The trained candidate (present after step 3 ran, passing or not).
    pub candidate: Option<Fitted>,
    /// Whether steps 1–2 passed: enough data, consistent enough to train on.
    pub consistent: bool,
}

/// Runs the gate: `train` is called only when steps 1 and 2 pass.
pub fn evaluate(
    feedback_events: u64,
    consistency: Consistency,
    settings: &GateSettings,
    train: impl FnOnce() -> Result<Fitted, TrainError>,
) -> GateOutcome {
    let mut reasons = Vec::with_capacity(3);
    let stop = |verdict, reasons| GateOutcome {
        verdict,
        reasons,
        candidate: None,
        consistent: false,
    };

    let enough = feedback_events >= settings.min_events && consistency.pairs >= settings.min_pairs;
    reasons.push(format!(
        "{feedback_events} feedback events (min_events {}) and {} same-context pairs (min_pairs {})",
        settings.min_events, consistency.pairs, settings.min_pairs
    ));
    if !enough {
        return stop(Verdict::Collecting, reasons);
    }

    let ratio = consistency.ratio().unwrap_or(0.0);
    let consistent = ratio >= settings.min_consistency;
    reasons.push(format!(
        "consistency ratio {ratio:.3} {} min_consistency {}",
        if consistent { ">=" } else { "<" },
        settings.min_consistency
    ));
    if !consistent {
        return stop(Verdict::Gated, reasons);
    }

    let (verdict, reason, candidate) = judge_candidate(train(), settings);
    reasons.push(reason);
    GateOutcome {
        verdict,
        reasons,
        candidate,
        consistent: true,
    }
}

/// Step 3 alone: a trained candidate passes when its validation accuracy (cross-validated
/// under `cv` selection) reaches the floor. The population model, which has no consistency
/// of its own, is judged by this step only.
pub fn judge_candidate(
    trained: Result<Fitted, TrainError>,
    settings: &GateSettings,
) -> (Verdict, String, Option<Fitted>) {
    match trained {
        Err(e) => (
            Verdict::Gated,
            format!("candidate could not be trained: {e}"),
            None,
        ),
        Ok(candidate) => {
            let report = &candidate.report;
            let accuracy = report.validation_accuracy;
            let passed = accuracy >= settings.min_validation_accuracy;
            // The paper's wording for the paper's method.
            let measure = match (report.selection, report.learner) {
                (SelectionMethod::Cv, learner) => {
                    format!("{learner} cross-validated accuracy")
                }
                (_, LearnerName::Paper) => "validation accuracy".to_string(),
                (_, learner) => format!("{learner} validation accuracy"),
            };
            let reason = format!(
                "candidate {measure} {accuracy:.3} {} min_validation_accuracy {}",
                if passed { ">=" } else { "<" },
                settings.min_validation_accuracy
            );
            let verdict = if passed {
                Verdict::Passed
            } else {
                Verdict::Gated
            };
            (verdict, reason, Some(candidate))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::model::Model;
    use crate::learn::network::Policy;
    use crate::learn::trainer::{StopReason, TrainingReport};
    use std::cell::Cell;

    fn candidate(validation_accuracy: f64) -> Result<Fitted, TrainError> {
        Ok(Fitted {
            model: Model::Paper(Policy::from_slice(&[0.0; Policy::PARAMS]).unwrap()),
            report: TrainingReport {
                steps: 1000,
                stop_reason: StopReason::Converged,
                curve: Vec::new(),
                train_accuracy: validation_accuracy,
                validation_accuracy,
                objective: 1.0,
                learner: LearnerName::Paper,
                selection: SelectionMethod::Split,
                candidates: Vec::new(),
                prior: None,
                span: None,
                off_policy: None,
            },
        })
    }

    fn counts(pairs: u64, consistent_pairs: u64) -> Consistency {
        Consistency {
            pairs,
            consistent_pairs,
        }
    }

    #[test]
    fn too_few_events_or_pairs_is_collecting_and_trains_nothing() {
        let trained = Cell::new(false);
        let s = GateSettings::default();
        let o = evaluate(19, counts(50, 50), &s, || {
            trained.set(true);
            candidate(1.0)
        });
        assert_eq!(o.verdict, Verdict::Collecting);
        let o2 = evaluate(100, counts(9, 9), &s, || {
            trained.set(true);
            candidate(1.0)
        });
        assert_eq!(o2.verdict, Verdict::Collecting);
        assert!(!trained.get());
        assert_eq!(o.reasons.len(), 1);
    }

    #[test]
    fn inconsistent_feedback_is_gated_before_any_training() {
        let trained = Cell::new(false);
        let o = evaluate(180, counts(90, 40), &GateSettings::default(), || {
            trained.set(true);
            candidate(1.0)
        });
        assert_eq!(o.verdict, Verdict::Gated);
        assert!(!trained.get(), "the trainer ran for a gated user");
        assert!(o.candidate.is_none());
        assert!(
            o.reasons[1].contains("0.444 < min_consistency 0.6"),
            "{:?}",
            o.reasons
        );
    }

    #[test]
    fn a_candidate_below_the_validation_floor_is_gated_but_kept_for_the_record() {
        let o = evaluate(180, counts(90, 80), &GateSettings::default(), || {
            candidate(0.69)
        });
        assert_eq!(o.verdict, Verdict::Gated);
        assert!(o.candidate.is_some());
        assert_eq!(o.reasons.len(), 3);
        let o = evaluate(180, counts(90, 80), &GateSettings::default(), || {
            candidate(0.7)
        });
        assert_eq!(o.verdict, Verdict::Passed);
    }

    #[test]
    fn a_training_error_is_a_gated_verdict_with_its_reason() {
        let o = evaluate(180, counts(90, 80), &GateSettings::default(), || {
            Err(TrainError::EmptyValidationSet)
        });
        assert_eq!(o.verdict, Verdict::Gated);
        assert!(o.reasons[2].contains("validation set is empty"));
    }

    fn estimate(events: u32, snips: f64, half_width: f64) -> crate::learn::off_policy::Estimate {
        crate::learn::off_policy::Estimate {
            events,
            ips: snips,
            snips,
            snips_low: snips - half_width,
            snips_high: snips + half_width,
        }
    }

    /// A passed outcome whose candidate's off-policy report holds `chosen` and `active`.
    fn passed_with(
        chosen: crate::learn::off_policy::Estimate,
        active: Option<crate::learn::off_policy::Estimate>,
    ) -> GateOutcome {
        let mut outcome = evaluate(40, counts(12, 12), &GateSettings::default(), || {
            candidate(0.9)
        });
        assert_eq!(outcome.verdict, Verdict::Passed);
        if let Some(c) = &mut outcome.candidate {
            c.report.off_policy = Some(crate::learn::off_policy::OffPolicyReport {
                chosen: Some(chosen),
                uniform: None,
                active,
            });
        }
        outcome
    }

    #[test]
    fn step_4_keeps_back_a_candidate_whose_interval_lies_below_the_published_model() {
        let settings = GateSettings::default();
        let mut below = passed_with(estimate(60, 0.6, 0.1), Some(estimate(60, 0.8, 0.05)));
        check_promotion(&mut below, &settings);
        assert_eq!(below.verdict, Verdict::Gated);
        assert!(
            below.reasons[3].contains("lies below"),
            "{:?}",
            below.reasons
        );
        assert!(below.candidate.is_some(), "recorded, not published");

        let mut reaches = passed_with(estimate(60, 0.72, 0.1), Some(estimate(60, 0.8, 0.05)));
        check_promotion(&mut reaches, &settings);
        assert_eq!(reaches.verdict, Verdict::Passed);
        assert!(
            reaches.reasons[3].contains("reaches"),
            "{:?}",
            reaches.reasons
        );

        let mut few = passed_with(estimate(30, 0.2, 0.1), Some(estimate(30, 0.8, 0.05)));
        check_promotion(&mut few, &settings);
        assert_eq!(few.verdict, Verdict::Passed);
        assert!(
            few.reasons[3].contains("30 logged decisions"),
            "{:?}",
            few.reasons
        );

        let mut first = passed_with(estimate(60, 0.2, 0.1), None);
        check_promotion(&mut first, &settings);
        assert_eq!(first.verdict, Verdict::Passed);
        assert!(
            first.reasons[3].contains("no published model"),
            "{:?}",
            first.reasons
        );

        let off = GateSettings {
            promotion_check: false,
            ..settings
        };
        let mut unchecked = passed_with(estimate(60, 0.6, 0.1), Some(estimate(60, 0.8, 0.05)));
        check_promotion(&mut unchecked, &off);
        assert_eq!(
            (unchecked.verdict, unchecked.reasons.len()),
            (Verdict::Passed, 3)
        );
    }
}

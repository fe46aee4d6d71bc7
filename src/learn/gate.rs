//! The consistency gate (`docs/gate.md`): whether a user's candidate model may be published.
//!
//! The steps run in order and the first failure is the verdict; later steps are skipped. In
//! particular the trainer is only called once the data has passed steps 1 and 2.

use serde::{Deserialize, Serialize};

use super::answer_bias::AnswerCheck;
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
    /// Step 2's answer-bias check: the answers must be seen to follow the action on
    /// randomized decisions (on; off for the paper).
    #[serde(default)]
    pub answer_bias_check: bool,
}

impl Default for GateSettings {
    fn default() -> Self {
        Self {
            min_events: 20,
            min_pairs: 10,
            min_consistency: 0.6,
            min_validation_accuracy: 0.7,
            promotion_check: true,
            answer_bias_check: true,
        }
    }
}

/// Logged decisions with known propensities a user needs before step 4 judges.
pub const MIN_LOGGED_FOR_PROMOTION: u32 = 50;

/// Step 4, after a candidate passed step 3 and its report holds the published model's
/// off-policy estimate on the decisions that model was not trained on (`published` says
/// whether there is one): a candidate whose SNIPS interval lies wholly below that estimate is
/// recorded with the reason and not published. Skipped, and the verdict says why, before a
/// published model, or with fewer than [`MIN_LOGGED_FOR_PROMOTION`] logged decisions for the
/// candidate or for the published model.
pub fn check_promotion(outcome: &mut GateOutcome, settings: &GateSettings, published: bool) {
    let Some(candidate) = &outcome.candidate else {
        return;
    };
    if !settings.promotion_check || outcome.verdict != Verdict::Passed {
        return;
    }
    let report = candidate.report.off_policy.unwrap_or_default();
    let logged = report.chosen.map_or(0, |e| e.events);
    let unseen = report.active.map_or(0, |e| e.events);
    let reason = match (report.chosen, report.active) {
        (_, None) if !published => {
            "promotion check skipped: no published model to compare with".to_string()
        }
        (Some(_), _) if logged >= MIN_LOGGED_FOR_PROMOTION && unseen < MIN_LOGGED_FOR_PROMOTION => {
            format!(
                "promotion check skipped: the published model has {unseen} logged decisions it was not trained on (needs {MIN_LOGGED_FOR_PROMOTION})"
            )
        }
        (Some(chosen), Some(active)) if logged >= MIN_LOGGED_FOR_PROMOTION => {
            let below = chosen.snips_high < active.snips;
            if below {
                outcome.verdict = Verdict::Gated;
                outcome.step = GateStep::Promotion;
            }
            format!(
                "candidate SNIPS {:.3} [{:.3}, {:.3}] on {logged} logged decisions {} the published model's {:.3} on the {unseen} it was not trained on",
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

/// The step that settled a verdict: the one that stopped the run, or `Passed` when none
/// did. Dashboards count verdicts by it; the reasons say the same in words.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum GateStep {
    /// Step 1: too few events or same-context pairs.
    Data,
    /// Step 2: the consistency ratio is below the threshold.
    Consistency,
    /// Step 2: the answers do not follow the action (the answer-bias check).
    Answers,
    /// Step 3: no candidate could be trained.
    Training,
    /// Step 3: the candidate validated below the threshold.
    Validation,
    /// Step 4: the candidate's off-policy estimate lies below the published model's.
    Promotion,
    /// Every step passed.
    Passed,
}

impl GateStep {
    /// Every step, in the gate's order.
    pub const ALL: [Self; 7] = [
        Self::Data,
        Self::Consistency,
        Self::Answers,
        Self::Training,
        Self::Validation,
        Self::Promotion,
        Self::Passed,
    ];

    /// The stored and serialised name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Data => "data",
            Self::Consistency => "consistency",
            Self::Answers => "answers",
            Self::Training => "training",
            Self::Validation => "validation",
            Self::Promotion => "promotion",
            Self::Passed => "passed",
        }
    }

    /// The step of a stored name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == name)
    }

    /// What the step checks, for people.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Data => "collecting: too few events or same-context pairs",
            Self::Consistency => "consistency ratio below the threshold",
            Self::Answers => "answers that do not follow the action",
            Self::Training => "no candidate could be trained",
            Self::Validation => "candidate validated below the threshold",
            Self::Promotion => "kept back by the off-policy promotion check",
            Self::Passed => "passed every step",
        }
    }
}

/// A verdict with a reason for every step that was evaluated, and the candidate if trained.
#[derive(Debug, Clone, PartialEq)]
pub struct GateOutcome {
    /// The verdict.
    pub verdict: Verdict,
    /// The step that settled it.
    pub step: GateStep,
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
    answers: AnswerCheck,
    settings: &GateSettings,
    train: impl FnOnce() -> Result<Fitted, TrainError>,
) -> GateOutcome {
    let mut reasons = Vec::with_capacity(3);
    let stop = |verdict, step, reasons| GateOutcome {
        verdict,
        step,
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
        return stop(Verdict::Collecting, GateStep::Data, reasons);
    }

    let ratio = consistency.ratio().unwrap_or(0.0);
    let consistent = ratio >= settings.min_consistency;
    reasons.push(format!(
        "consistency ratio {ratio:.3} {} min_consistency {}",
        if consistent { ">=" } else { "<" },
        settings.min_consistency
    ));
    if !consistent {
        return stop(Verdict::Gated, GateStep::Consistency, reasons);
    }
    if settings.answer_bias_check {
        let (trusted, reason) = answers.judge();
        reasons.push(reason);
        if !trusted {
            return stop(Verdict::Gated, GateStep::Answers, reasons);
        }
    }

    let (verdict, reason, candidate) = judge_candidate(train(), settings);
    reasons.push(reason);
    GateOutcome {
        verdict,
        step: step_of(verdict, candidate.is_some()),
        reasons,
        candidate,
        consistent: true,
    }
}

/// The step that settled step 3's verdict: training, validation, or none.
pub fn step_of(verdict: Verdict, trained: bool) -> GateStep {
    match (verdict, trained) {
        (Verdict::Passed, _) => GateStep::Passed,
        (_, false) => GateStep::Training,
        (_, true) => GateStep::Validation,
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
mod tests;

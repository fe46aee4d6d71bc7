//! The logistic learners: importance-weighted logistic regression on a feature basis with a
//! roughness penalty, by Newton's method ([`crate::learn::logistic`]).

use std::sync::Arc;

use super::{Fitted, Learner, LearnerName, importance_weight};
use crate::domain::action::Action;
use crate::learn::Feedback;
use crate::learn::evaluation::feedback_accuracy;
use crate::learn::features::{Basis, Row};
use crate::learn::hyperparams::ValidHyperparams;
use crate::learn::logistic::{Fit, Problem};
use crate::learn::model::{LogisticModel, Model};
use crate::learn::selection::SelectionMethod;
use crate::learn::trainer::{StopReason, TrainError, TrainingReport};

/// Strengths of the roughness penalty that selection tries, strongest first.
const STRENGTHS: [Option<f64>; 3] = [Some(10.0), Some(1.0), Some(0.1)];

/// Logistic regression on a basis.
pub(super) struct PenalisedLogistic(pub(super) Basis);

/// A basis's inputs for one training set: rows, labels and weights, built once per path.
struct Prepared {
    rows: Vec<Row>,
    labels: Vec<f64>,
    weights: Vec<f64>,
    penalty: Vec<f64>,
}

impl PenalisedLogistic {
    fn prepare(&self, training: &[Feedback]) -> Prepared {
        let basis = self.0;
        let rows = training
            .iter()
            .map(|f| basis.row(&f.context.normalised()))
            .collect();
        let labels = training
            .iter()
            .map(|f| f64::from(u8::from(f.implied_action() == Action::LaneChange)))
            .collect();
        // Scaled to mean 1, so a strength means the same whatever the logging policy was.
        let mut weights: Vec<f64> = training
            .iter()
            .map(|f| importance_weight(f.propensity))
            .collect();
        let mean = weights.iter().sum::<f64>() / weights.len().max(1) as f64;
        weights.iter_mut().for_each(|w| *w /= mean);
        Prepared {
            rows,
            labels,
            weights,
            penalty: basis.penalty(),
        }
    }

    fn problem<'a>(&self, prepared: &'a Prepared) -> Problem<'a> {
        Problem {
            rows: &prepared.rows,
            labels: &prepared.labels,
            weights: &prepared.weights,
            penalty: &prepared.penalty,
            dim: self.0.len(),
        }
    }

    fn fitted(
        &self,
        fit: Fit,
        training: &[Feedback],
        held_out: &[Feedback],
    ) -> Result<Fitted, TrainError> {
        let model = Model::Logistic(Arc::new(
            LogisticModel::new(self.0, fit.weights).map_err(|_| TrainError::Diverged)?,
        ));
        let train_accuracy = feedback_accuracy(&model, training).unwrap_or(0.0);
        let validation_accuracy = feedback_accuracy(&model, held_out).unwrap_or(train_accuracy);
        Ok(Fitted {
            report: TrainingReport {
                steps: fit.iterations,
                stop_reason: if fit.converged {
                    StopReason::Converged
                } else {
                    StopReason::StepCap
                },
                curve: Vec::new(),
                train_accuracy,
                validation_accuracy,
                objective: -fit.loss / training.len() as f64,
                learner: self.name(),
                selection: SelectionMethod::Split,
                candidates: Vec::new(),
                prior: None,
                span: None,
                off_policy: None,
            },
            model,
        })
    }
}

impl Learner for PenalisedLogistic {
    fn name(&self) -> LearnerName {
        LearnerName::of_basis(self.0)
    }
    fn parameters(&self) -> usize {
        self.0.len()
    }
    fn strengths(&self) -> &'static [Option<f64>] {
        &STRENGTHS
    }
    fn holds_out(&self) -> bool {
        false
    }
    fn fit(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        strength: Option<f64>,
        _hyperparams: &ValidHyperparams,
        _seed: u64,
    ) -> Result<Fitted, TrainError> {
        if training.is_empty() {
            return Err(TrainError::EmptyTrainingSet);
        }
        let prepared = self.prepare(training);
        let fit = self
            .problem(&prepared)
            .fit(strength.unwrap_or(1.0), &vec![0.0; self.0.len()]);
        self.fitted(fit, training, held_out)
    }

    fn fit_path(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        _hyperparams: &ValidHyperparams,
        _seed: u64,
    ) -> Vec<Result<Fitted, TrainError>> {
        if training.is_empty() {
            return STRENGTHS
                .iter()
                .map(|_| Err(TrainError::EmptyTrainingSet))
                .collect();
        }
        let prepared = self.prepare(training);
        let problem = self.problem(&prepared);
        let mut start = vec![0.0; self.0.len()];
        STRENGTHS
            .iter()
            .map(|strength| {
                let fit = problem.fit(strength.unwrap_or(1.0), &start);
                start.clone_from(&fit.weights);
                self.fitted(fit, training, held_out)
            })
            .collect()
    }

    fn fit_path_near(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        hyperparams: &ValidHyperparams,
        seed: u64,
        near: &[Result<Fitted, TrainError>],
    ) -> Vec<Result<Fitted, TrainError>> {
        if training.is_empty() || near.len() != STRENGTHS.len() {
            return self.fit_path(training, held_out, hyperparams, seed);
        }
        let prepared = self.prepare(training);
        let problem = self.problem(&prepared);
        STRENGTHS
            .iter()
            .zip(near)
            .map(|(strength, near)| {
                // A fold's optimum lies close to the whole data's: a few Newton steps away.
                let start = match near {
                    Ok(Fitted {
                        model: Model::Logistic(m),
                        ..
                    }) if m.basis() == self.0 => m.weights().to_vec(),
                    _ => vec![0.0; self.0.len()],
                };
                let fit = problem.fit(strength.unwrap_or(1.0), &start);
                self.fitted(fit, training, held_out)
            })
            .collect()
    }
}

//! The paper's learner: its network and trainer, unchanged.

use super::{Fitted, Learner, LearnerName};
use crate::learn::Feedback;
use crate::learn::hyperparams::ValidHyperparams;
use crate::learn::model::Model;
use crate::learn::network::Policy;
use crate::learn::trainer::{TrainError, Trained, train, train_unrecorded};

/// [`train`] on the network; importance weights are ignored, as the paper does.
pub(super) struct PaperLearner;

impl Learner for PaperLearner {
    fn name(&self) -> LearnerName {
        LearnerName::Paper
    }
    fn parameters(&self) -> usize {
        Policy::PARAMS
    }
    fn strengths(&self) -> &'static [Option<f64>] {
        &[None]
    }
    fn holds_out(&self) -> bool {
        true
    }
    fn fit(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        _strength: Option<f64>,
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Result<Fitted, TrainError> {
        train(training, held_out, hyperparams, seed).map(fitted)
    }
    /// Without the learning curve, which nobody reads for a member.
    fn fit_unreported(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        _strength: Option<f64>,
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Result<Fitted, TrainError> {
        train_unrecorded(training, held_out, hyperparams, seed).map(fitted)
    }
    /// Without the learning curve, which nobody reads for a fold.
    fn fit_path_to_score(
        &self,
        training: &[Feedback],
        held_out: &[Feedback],
        hyperparams: &ValidHyperparams,
        seed: u64,
    ) -> Vec<Result<Fitted, TrainError>> {
        vec![self.fit_unreported(training, held_out, None, hyperparams, seed)]
    }
}

fn fitted(trained: Trained) -> Fitted {
    Fitted {
        model: Model::paper(trained.policy),
        report: trained.report,
    }
}

//! The paper's learner: its network and trainer, unchanged.

use super::{Fitted, Learner, LearnerName};
use crate::learn::Feedback;
use crate::learn::hyperparams::ValidHyperparams;
use crate::learn::model::Model;
use crate::learn::network::Policy;
use crate::learn::trainer::{TrainError, train};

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
        let trained = train(training, held_out, hyperparams, seed)?;
        Ok(Fitted {
            model: Model::Paper(trained.policy),
            report: trained.report,
        })
    }
}

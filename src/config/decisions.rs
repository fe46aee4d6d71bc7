//! The decision path's settings: exploration and the safety envelope
//! (`docs/exploration.md`).

use clap::Args;

use crate::serving::decide::DecisionSettings;
use crate::serving::envelope::Envelope;
use crate::serving::exploration::Exploration;

/// How decisions explore, and the limits none crosses.
#[derive(Debug, Clone, Args)]
pub struct DecisionArgs {
    /// What `explore: true` does: `thompson` (the arm of one member of the model's bootstrap
    /// ensemble, drawn at random), `epsilon` (the policy's arm, except with probability ε a
    /// fair coin's) or `uniform` (a fair coin, the paper's logging policy).
    #[arg(long, env = "TACTICIAN_EXPLORATION", default_value = "thompson")]
    pub exploration: String,
    /// ε of the `epsilon` strategy (and of `thompson` for a model without an ensemble),
    /// above 0 and at most 1.
    #[arg(long, env = "TACTICIAN_EPSILON", default_value_t = 0.1)]
    pub epsilon: f64,
    /// Members of each model's Thompson-sampling ensemble, 2 to 64 (trained under
    /// `thompson` only).
    #[arg(long, env = "TACTICIAN_ENSEMBLE_SIZE", default_value_t = 8)]
    pub ensemble_size: u32,
    /// Least probability `thompson` gives either arm, above 0 and below 0.5.
    #[arg(long, env = "TACTICIAN_MIN_PROPENSITY", default_value_t = 0.05)]
    pub min_propensity: f64,
    /// Safety envelope: no lane change with the rear car closer than this, m (0: off).
    #[arg(long, env = "TACTICIAN_MIN_REAR_GAP_M", default_value_t = 0.0)]
    pub min_rear_gap_m: f64,
    /// Safety envelope: no lane change with the rear car closer than this in time at its
    /// speed, s (0: off).
    #[arg(long, env = "TACTICIAN_MIN_REAR_TIME_GAP_S", default_value_t = 0.0)]
    pub min_rear_time_gap_s: f64,
}

impl DecisionArgs {
    /// The settings, checked.
    pub fn settings(&self) -> Result<DecisionSettings, String> {
        Ok(DecisionSettings {
            exploration: Exploration::new(
                &self.exploration,
                self.epsilon,
                self.ensemble_size,
                self.min_propensity,
            )?,
            envelope: Envelope::new(self.min_rear_gap_m, self.min_rear_time_gap_s)?,
        })
    }

    /// Members the worker trains beside each model: 0 unless `thompson` (the settings are
    /// checked at start, so unchecked ones train none).
    pub fn ensemble_members(&self) -> u32 {
        self.settings()
            .map_or(0, |d| d.exploration.ensemble_members())
    }
}

//! The safety envelope's limits as the online protocol counts them.

use serde::Serialize;

use crate::domain::context::Context;

/// The safety envelope's limits (`--min-rear-gap-m`, `--min-rear-time-gap-s`; 0 is off).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Limits {
    /// Least rear gap for a lane change, m.
    pub min_rear_gap_m: f64,
    /// Least rear time gap at the rear car's speed, s.
    pub min_rear_time_gap_s: f64,
}

impl Limits {
    /// Whether a lane change in `context` crosses a limit: the rule as documented, written
    /// apart from [`Envelope::check`](crate::serving::envelope::Envelope::check) so that
    /// the count checks it.
    pub(super) fn crossed_by(&self, context: &Context) -> bool {
        let [_, rear_gap, rear_speed_kph] = context.values();
        rear_gap < self.min_rear_gap_m
            || (rear_speed_kph > 0.0
                && rear_gap / (rear_speed_kph / 3.6) < self.min_rear_time_gap_s)
    }
}

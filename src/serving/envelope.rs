//! The operator's safety envelope (`docs/exploration.md`, "The safety envelope"): limits on
//! the gap to the rear car that no decision crosses, whatever policy or strategy answers.
//!
//! The check is on the context alone, so it holds for personal, population and default
//! policies, greedy and exploring, single and batch alike: a context inside the envelope is
//! answered `lane_keep` with propensity 1.

use serde::Serialize;

use crate::domain::context::Context;

/// The limit a constrained decision met.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Constraint {
    /// The rear gap is below `--min-rear-gap-m`.
    MinRearGapM,
    /// The rear gap is closer in time than `--min-rear-time-gap-s` at the rear car's speed.
    MinRearTimeGapS,
}

impl Constraint {
    /// The name the API gives it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::MinRearGapM => "min_rear_gap_m",
            Self::MinRearTimeGapS => "min_rear_time_gap_s",
        }
    }
}

/// The limits; 0 switches a limit off.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Envelope {
    min_rear_gap_m: f64,
    min_rear_time_gap_s: f64,
}

impl Envelope {
    /// No limits: every context is outside the envelope.
    pub const OFF: Self = Self {
        min_rear_gap_m: 0.0,
        min_rear_time_gap_s: 0.0,
    };

    /// The limits, each a finite number of at least 0.
    pub fn new(min_rear_gap_m: f64, min_rear_time_gap_s: f64) -> Result<Self, String> {
        for (name, value) in [
            ("--min-rear-gap-m", min_rear_gap_m),
            ("--min-rear-time-gap-s", min_rear_time_gap_s),
        ] {
            if !value.is_finite() || value < 0.0 {
                return Err(format!(
                    "{name} must be a finite number of at least 0 (0: off), got {value}"
                ));
            }
        }
        Ok(Self {
            min_rear_gap_m,
            min_rear_time_gap_s,
        })
    }

    /// The limit `context` is inside of, if any: the rear gap first, then the time gap (the
    /// rear gap over the rear car's speed in m/s; a rear car standing still imposes none).
    /// A context exactly at a limit is outside it.
    pub fn check(&self, context: &Context) -> Option<Constraint> {
        let [_, rear_gap, rear_speed_kph] = context.values();
        if rear_gap < self.min_rear_gap_m {
            return Some(Constraint::MinRearGapM);
        }
        let speed_mps = rear_speed_kph / 3.6;
        if self.min_rear_time_gap_s > 0.0
            && speed_mps > 0.0
            && rear_gap < self.min_rear_time_gap_s * speed_mps
        {
            return Some(Constraint::MinRearTimeGapS);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(front: f64, rear: f64, speed: f64) -> Context {
        Context::new([front, rear, speed]).unwrap()
    }

    #[test]
    fn limits_hold_below_them_and_not_at_them() {
        let envelope = Envelope::new(15.0, 1.0).unwrap();
        assert_eq!(
            envelope.check(&ctx(50.0, 14.9, 0.0)),
            Some(Constraint::MinRearGapM)
        );
        assert_eq!(envelope.check(&ctx(50.0, 15.0, 0.0)), None);
        // 90 km/h is 25 m/s: one second is 25 m.
        assert_eq!(
            envelope.check(&ctx(50.0, 24.9, 90.0)),
            Some(Constraint::MinRearTimeGapS)
        );
        assert_eq!(envelope.check(&ctx(50.0, 25.0, 90.0)), None);
        // A rear car at 0 km/h imposes no time gap, however close.
        assert_eq!(
            Envelope::new(0.0, 5.0).unwrap().check(&ctx(50.0, 1.0, 0.0)),
            None
        );
        assert_eq!(Envelope::OFF.check(&ctx(0.0, 0.0, 400.0)), None);
    }

    #[test]
    fn negative_or_non_finite_limits_are_refused_with_the_flag() {
        assert!(
            Envelope::new(-1.0, 0.0)
                .unwrap_err()
                .contains("--min-rear-gap-m")
        );
        assert!(
            Envelope::new(0.0, f64::NAN)
                .unwrap_err()
                .contains("--min-rear-time-gap-s")
        );
    }
}

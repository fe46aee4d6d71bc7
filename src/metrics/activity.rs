//! This process's decisions and feedback per minute, for the dashboard: the cumulative
//! counters sampled once a minute into the last hour's samples, so that the request path
//! pays nothing for the chart.

use std::collections::VecDeque;
use std::sync::Mutex;

/// Samples kept: an hour of minutes, and the one before its first.
const KEPT: usize = 61;

/// The counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sample {
    at_ms: i64,
    decisions: u64,
    feedback: u64,
}

/// What happened in one interval between samples (about a minute; the last one runs until
/// now).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Minute {
    /// When it started, ms since the epoch.
    pub start_ms: i64,
    /// When it ended (now, for the last).
    pub end_ms: i64,
    /// Decisions served.
    pub decisions: u64,
    /// Feedback events stored.
    pub feedback: u64,
}

/// The last hour's samples of the counters.
#[derive(Debug, Default)]
pub struct Activity {
    samples: Mutex<VecDeque<Sample>>,
}

impl Activity {
    /// Records the counters' values at `at_ms`.
    pub fn sample(&self, at_ms: i64, decisions: u64, feedback: u64) {
        let mut samples = self.samples.lock().unwrap_or_else(|p| p.into_inner());
        if samples.len() == KEPT {
            samples.pop_front();
        }
        samples.push_back(Sample {
            at_ms,
            decisions,
            feedback,
        });
    }

    /// The intervals between the samples, oldest first, and the one from the last sample
    /// to `now_ms`, when the counters stand at `decisions` and `feedback`.
    pub fn minutes(&self, now_ms: i64, decisions: u64, feedback: u64) -> Vec<Minute> {
        let samples = self.samples.lock().unwrap_or_else(|p| p.into_inner());
        let now = Sample {
            at_ms: now_ms,
            decisions,
            feedback,
        };
        samples
            .iter()
            .zip(samples.iter().skip(1).chain(std::iter::once(&now)))
            .map(|(from, to)| Minute {
                start_ms: from.at_ms,
                end_ms: to.at_ms,
                decisions: to.decisions.saturating_sub(from.decisions),
                feedback: to.feedback.saturating_sub(from.feedback),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minutes_are_the_differences_between_samples_and_now() {
        let activity = Activity::default();
        assert!(
            activity.minutes(5, 3, 1).is_empty(),
            "nothing before a sample"
        );
        activity.sample(0, 0, 0);
        activity.sample(60_000, 10, 2);
        let minutes = activity.minutes(90_000, 15, 2);
        assert_eq!(
            minutes,
            [
                Minute {
                    start_ms: 0,
                    end_ms: 60_000,
                    decisions: 10,
                    feedback: 2
                },
                Minute {
                    start_ms: 60_000,
                    end_ms: 90_000,
                    decisions: 5,
                    feedback: 0
                },
            ]
        );
    }

    #[test]
    fn only_the_last_hour_is_kept() {
        let activity = Activity::default();
        for m in 0..100u64 {
            activity.sample(m as i64 * 60_000, m, 0);
        }
        let minutes = activity.minutes(100 * 60_000, 100, 0);
        assert_eq!(minutes.len(), KEPT);
        assert_eq!(minutes[0].start_ms, 39 * 60_000);
        assert!(minutes.iter().all(|m| m.decisions == 1));
    }
}

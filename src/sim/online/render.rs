//! The online report as a plain-text table.

use std::fmt::Write as _;

use super::{CONSISTENT, OnlineReport, UNRELIABLE_EACH};

/// The online report as a plain-text table.
pub fn render(report: &OnlineReport) -> String {
    let mut out = format!(
        "Tactician reproduce --protocol online: {CONSISTENT} consistent, {UNRELIABLE_EACH} \
         answer-biased and {UNRELIABLE_EACH} random users, {} rounds, seed {}; envelope: rear \
         gap {} m, rear time gap {} s\n\n",
        report.rounds, report.seed, report.limits.min_rear_gap_m, report.limits.min_rear_time_gap_s
    );
    let _ = writeln!(
        out,
        "{:<14} {:>10} {:>14} {:>15} {:>18} {:>14} {:>14} {:>12} {:>11}",
        "strategy",
        "agreement",
        "last 100",
        "final accuracy",
        "consistent passed",
        "biased passed",
        "random passed",
        "constrained",
        "violations"
    );
    for row in &report.strategies {
        let passed = |kind: &str| {
            row.passed
                .iter()
                .find(|(k, _)| k == kind)
                .map_or(0.0, |(_, v)| *v)
        };
        let _ = writeln!(
            out,
            "{:<14} {:>10.3} {:>14.3} {:>15.3} {:>18.2} {:>14.2} {:>14.2} {:>12.3} {:>11}",
            row.strategy,
            row.agreement,
            row.agreement_last_100,
            row.final_accuracy,
            passed("consistent"),
            passed("biased"),
            passed("random"),
            row.constrained,
            row.envelope_violations
        );
    }
    out
}

//! The fleet at a glance: users counted by status, verdict and step, and the distributions
//! of their consistency ratios and published accuracies, aggregated in the database so that
//! reading them costs the same for ten users as for a hundred thousand.

use async_trait::async_trait;

use super::StoreError;
use super::rows::{self, Columns};
use crate::learn::gate::{GateStep, Verdict};

/// Aggregates over every user.
#[async_trait]
pub trait Fleet: Send + Sync {
    /// The fleet's counts, its distributions in `bins` equal bins over [0, 1].
    async fn fleet_summary(&self, bins: u32) -> Result<FleetSummary, StoreError>;
}

/// The fleet at a glance ([`Fleet::fleet_summary`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FleetSummary {
    /// Users by status: `collecting`, `gated`, `active`.
    pub by_status: [i64; 3],
    /// Users by their latest verdict and the step that settled it, in the gate's order.
    pub by_step: Vec<(Verdict, GateStep, i64)>,
    /// Users by consistency ratio at their latest run ([`bin_of`]); users without a ratio
    /// are not counted.
    pub consistency: Vec<i64>,
    /// Users by their published model's validation accuracy, in the same bins.
    pub accuracy: Vec<i64>,
}

/// Which of `bins` equal bins over [0, 1] holds `x`: ⌊x · bins⌋, with 1 in the last. Both
/// stores compute the same in SQL, with the same floating-point product.
pub fn bin_of(x: f64, bins: u32) -> usize {
    let top = bins.max(1) - 1;
    ((x * f64::from(bins.max(1))).floor().max(0.0) as u32).min(top) as usize
}

/// Collects the rows of the stores' queries into a summary: both stores' queries name their
/// columns alike, and their rows are read here through [`Columns`].
#[derive(Debug)]
pub(crate) struct Tally(FleetSummary);

impl Tally {
    pub(crate) fn new(bins: u32) -> Self {
        let bins = bins.max(1) as usize;
        Self(FleetSummary {
            consistency: vec![0; bins],
            accuracy: vec![0; bins],
            ..FleetSummary::default()
        })
    }

    /// Rows of `status` (0 collecting, 1 gated, 2 active) and `n`.
    pub(crate) fn statuses(&mut self, rows: &[impl Columns]) -> Result<(), StoreError> {
        for row in rows {
            self.status(row.int("status")?, row.int("n")?);
        }
        Ok(())
    }

    /// Rows of `verdict`, `step` and `n`.
    pub(crate) fn steps(&mut self, rows: &[impl Columns]) -> Result<(), StoreError> {
        for row in rows {
            let verdict = rows::verdict(&row.text("verdict")?)?;
            let step = rows::step(&row.text("step")?)?;
            self.step(verdict, step, row.int("n")?);
        }
        Ok(())
    }

    /// Rows of `accuracy` (a flag: which histogram), `bin` and `n`.
    pub(crate) fn bins(&mut self, rows: &[impl Columns]) -> Result<(), StoreError> {
        for row in rows {
            self.bin(row.flag("accuracy")?, row.int("bin")?, row.int("n")?);
        }
        Ok(())
    }

    /// `n` users of status code 0 (collecting), 1 (gated) or 2 (active).
    fn status(&mut self, code: i64, n: i64) {
        if let Some(slot) = usize::try_from(code)
            .ok()
            .and_then(|c| self.0.by_status.get_mut(c))
        {
            *slot += n;
        }
    }

    /// `n` users whose latest run ended with `verdict` at `step`.
    fn step(&mut self, verdict: Verdict, step: GateStep, n: i64) {
        self.0.by_step.push((verdict, step, n));
    }

    /// `n` users in bin `bin` of the consistency (`accuracy` false) or accuracy histogram.
    fn bin(&mut self, accuracy: bool, bin: i64, n: i64) {
        let bins = if accuracy {
            &mut self.0.accuracy
        } else {
            &mut self.0.consistency
        };
        if let Some(slot) = usize::try_from(bin).ok().and_then(|b| bins.get_mut(b)) {
            *slot += n;
        }
    }

    pub(crate) fn done(mut self) -> FleetSummary {
        self.0
            .by_step
            .sort_by_key(|(_, step, _)| GateStep::ALL.iter().position(|s| s == step));
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_split_the_unit_interval_evenly_and_keep_one_in_the_last() {
        assert_eq!(bin_of(0.0, 20), 0);
        assert_eq!(bin_of(0.049, 20), 0);
        assert_eq!(bin_of(0.05, 20), 1);
        assert_eq!(bin_of(0.999, 20), 19);
        assert_eq!(bin_of(1.0, 20), 19);
        assert_eq!(bin_of(0.5, 1), 0);
    }
}

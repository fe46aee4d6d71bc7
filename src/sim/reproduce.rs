//! Replays the paper's experiment on simulated subjects over many seeds
//! (`docs/learning.md`, "Reproducing the paper").
//!
//! Each seed runs every subject through the protocol, the consistency gate and the trainer
//! exactly as the service does, then fills the TABLE III matrix over the subjects that pass.
//! Figures are reported as mean ± sd over the seeds.

use std::fmt::Write as _;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::subjects::{PANEL, Session, Subject, run_protocol};
use crate::learn::Demonstration;
use crate::learn::answer_bias::AnswerCheck;
use crate::learn::consistency::consistency;
use crate::learn::evaluation::{cross_matrix, customized_means};
use crate::learn::gate::{GateSettings, Verdict, evaluate};
use crate::learn::hyperparams::ValidHyperparams;
use crate::learn::model::Model;
use crate::learn::selection::{SelectionSettings, select};

/// What to replay.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// Number of seeds.
    pub seeds: u64,
    /// First seed.
    pub seed_base: u64,
    /// The subjects.
    pub subjects: Vec<Subject>,
    /// Learners and how they are chosen, with the trainer's settings.
    pub selection: SelectionSettings,
    /// Gate settings.
    pub gate: GateSettings,
}

impl Experiment {
    /// The paper's panel with the default settings.
    pub fn paper(seeds: u64, seed_base: u64, hyperparams: ValidHyperparams) -> Self {
        Self {
            seeds,
            seed_base,
            subjects: PANEL.to_vec(),
            selection: SelectionSettings::paper(hyperparams, 0.2),
            gate: GateSettings {
                answer_bias_check: false,
                ..GateSettings::default()
            },
        }
    }
}

/// Mean and sample standard deviation over seeds (sd 0 for a single value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanSd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub sd: f64,
}

impl MeanSd {
    /// Of the given values; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len() as f64;
        let mean = crate::learn::evaluation::mean(values)?;
        let sd = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Some(Self { mean, sd })
    }
}

/// One subject's line of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SubjectSummary {
    /// Subject name.
    pub name: String,
    /// Consistency ratio over seeds.
    pub consistency_ratio: Option<MeanSd>,
    /// Whether the gate rejected the subject in most seeds.
    pub gated: bool,
    /// Share of seeds in which the gate rejected the subject.
    pub gated_fraction: f64,
}

/// The reproduction's result, in the JSON shape `docs/commands.md` gives.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Number of seeds.
    pub seeds: u64,
    /// First seed.
    pub seed_base: u64,
    /// Every subject's consistency and verdict.
    pub subjects: Vec<SubjectSummary>,
    /// The subjects that pass, in panel order: rows (test sets) and columns (models).
    pub matrix_subjects: Vec<String>,
    /// `matrix[i][j]`: model j on test set i.
    pub matrix: Vec<Vec<Option<MeanSd>>>,
    /// Mean of the diagonal.
    pub customized_mean: Option<MeanSd>,
    /// Mean of the off-diagonal cells.
    pub non_customized_mean: Option<MeanSd>,
    /// The ceiling: each kept subject's own noiseless rule on its test set (the test set is
    /// the subject's noisy designations), averaged like the diagonal.
    pub oracle_mean: Option<MeanSd>,
    /// The same protocol under the service's default settings (learners chosen by
    /// cross-validation), when it was run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_settings: Option<Box<Report>>,
}

/// One subject in one seed.
struct Outcome {
    ratio: Option<f64>,
    model: Option<Model>,
    test_set: Vec<Demonstration>,
    /// The subject's noiseless rule on its test set.
    oracle: f64,
}

/// SplitMix64 of the seed, subject and purpose: independent streams for every run.
pub(crate) fn derive(seed: u64, subject: usize, purpose: u64) -> u64 {
    crate::learn::seeds::scramble(
        seed.wrapping_add((subject as u64).wrapping_mul(crate::learn::seeds::GOLDEN))
            .wrapping_add(purpose.wrapping_mul(0xD1B5_4A32_D192_ED03)),
    )
}

fn run_subject(exp: &Experiment, seed: u64, index: usize) -> Outcome {
    let subject = &exp.subjects[index];
    let mut rng = ChaCha8Rng::seed_from_u64(derive(seed, index, 0));
    let Session { feedback, test_set } = run_protocol(subject, &mut rng);
    let counts = consistency(feedback.iter().map(|(_, f)| f));
    let answers = AnswerCheck::of(feedback.iter().map(|(_, f)| f));
    let outcome = evaluate(feedback.len() as u64, counts, answers, &exp.gate, || {
        select(&feedback, &exp.selection, derive(seed, index, 1), None)
    });
    let oracle = test_set
        .iter()
        .filter(|d| subject.preference(&d.context) == d.action)
        .count() as f64
        / test_set.len().max(1) as f64;
    Outcome {
        oracle,
        ratio: counts.ratio(),
        model: (outcome.verdict == Verdict::Passed)
            .then_some(outcome.candidate)
            .flatten()
            .map(|c| c.model),
        test_set,
    }
}

/// Runs every seed on all cores; `tick` is called once per subject run, from any thread.
pub fn run(exp: &Experiment, tick: &(dyn Fn() + Sync)) -> Report {
    let seeds: Vec<u64> = (0..exp.seeds)
        .map(|k| exp.seed_base.wrapping_add(k))
        .collect();
    let per_seed: Vec<Vec<Outcome>> = super::parallel_map(&seeds, |&seed| {
        (0..exp.subjects.len())
            .map(|i| {
                let outcome = run_subject(exp, seed, i);
                tick();
                outcome
            })
            .collect()
    });
    summarise(exp, &per_seed)
}

fn summarise(exp: &Experiment, per_seed: &[Vec<Outcome>]) -> Report {
    let n_seeds = per_seed.len().max(1) as f64;
    let subjects: Vec<SubjectSummary> = exp
        .subjects
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let ratios: Vec<f64> = per_seed.iter().filter_map(|o| o[i].ratio).collect();
            let gated = per_seed.iter().filter(|o| o[i].model.is_none()).count() as f64 / n_seeds;
            SubjectSummary {
                name: s.name.to_string(),
                consistency_ratio: MeanSd::of(&ratios),
                gated: gated > 0.5,
                gated_fraction: gated,
            }
        })
        .collect();
    let kept: Vec<usize> = (0..subjects.len())
        .filter(|&i| !subjects[i].gated)
        .collect();

    let k = kept.len();
    let mut cells: Vec<Vec<Vec<f64>>> = vec![vec![Vec::new(); k]; k];
    let (mut customized, mut non_customized, mut oracle) = (Vec::new(), Vec::new(), Vec::new());
    for outcomes in per_seed {
        let kept_oracle: Vec<f64> = kept.iter().map(|&i| outcomes[i].oracle).collect();
        oracle.extend(crate::learn::evaluation::mean(&kept_oracle));
        let tests: Vec<&[Demonstration]> =
            kept.iter().map(|&i| &outcomes[i].test_set[..]).collect();
        let models: Vec<Option<&Model>> =
            kept.iter().map(|&i| outcomes[i].model.as_ref()).collect();
        let matrix = cross_matrix(&tests, &models);
        for (row, values) in matrix.iter().enumerate() {
            for (col, v) in values.iter().enumerate() {
                cells[row][col].extend(*v);
            }
        }
        let (c, nc) = customized_means(&matrix);
        customized.extend(c);
        non_customized.extend(nc);
    }
    Report {
        seeds: exp.seeds,
        seed_base: exp.seed_base,
        matrix_subjects: kept.iter().map(|&i| subjects[i].name.clone()).collect(),
        subjects,
        matrix: cells
            .iter()
            .map(|row| row.iter().map(|v| MeanSd::of(v)).collect())
            .collect(),
        customized_mean: MeanSd::of(&customized),
        non_customized_mean: MeanSd::of(&non_customized),
        oracle_mean: MeanSd::of(&oracle),
        default_settings: None,
    }
}

fn show(v: Option<MeanSd>) -> String {
    v.map_or_else(
        || "—".to_string(),
        |m| format!("{:.3} ± {:.3}", m.mean, m.sd),
    )
}

/// The report as a plain-text table, with the paper's figures beside ours.
pub fn render_table(report: &Report) -> String {
    let mut out = String::new();
    let paper_ratio = ["0.890", "0.867", "0.787", "0.440"];
    let _ = writeln!(
        out,
        "Tactician reproduce: {} seeds from {}\n",
        report.seeds, report.seed_base
    );
    let _ = writeln!(
        out,
        "{:<8} {:<16} {:<8} {:<14} paper ratio",
        "subject", "consistency", "gated", "gated share"
    );
    for (i, s) in report.subjects.iter().enumerate() {
        let _ = writeln!(
            out,
            "{:<8} {:<16} {:<8} {:<14.2} {}",
            s.name,
            show(s.consistency_ratio),
            if s.gated { "yes" } else { "no" },
            s.gated_fraction,
            paper_ratio.get(i).copied().unwrap_or("")
        );
    }
    let _ = writeln!(out, "\nTest accuracy (rows: test set, columns: model)");
    let _ = write!(out, "{:<10}", "");
    for name in &report.matrix_subjects {
        let _ = write!(out, "{name:<16}");
    }
    let _ = writeln!(out);
    for (name, row) in report.matrix_subjects.iter().zip(&report.matrix) {
        let _ = write!(out, "{name:<10}");
        for cell in row {
            let _ = write!(out, "{:<16}", show(*cell));
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "\ncustomized mean      {}   (paper 0.861)",
        show(report.customized_mean)
    );
    let _ = writeln!(
        out,
        "non-customized mean  {}   (paper 0.757)",
        show(report.non_customized_mean)
    );
    if let Some(d) = &report.default_settings {
        let gated: Vec<&str> = d
            .subjects
            .iter()
            .filter(|s| s.gated)
            .map(|s| s.name.as_str())
            .collect();
        let _ = writeln!(
            out,
            "\nThe default settings (learners chosen by cross-validation; gated: {})",
            if gated.is_empty() {
                "none".to_string()
            } else {
                gated.join(", ")
            }
        );
        let _ = writeln!(out, "customized mean      {}", show(d.customized_mean));
        let _ = writeln!(out, "non-customized mean  {}", show(d.non_customized_mean));
        let _ = writeln!(
            out,
            "the subjects' own noiseless rules on their test sets: {}",
            show(d.oracle_mean)
        );
    }
    out
}

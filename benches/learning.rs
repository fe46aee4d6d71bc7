//! Criterion benchmarks of the learning core against a plain-loop baseline of the same
//! arithmetic (fixed arrays, no abstractions), measured in the same run.
//!
//! Targets: forward pass and training step within 1.3× of the baseline; a full retrain on
//! 180 events to the paper's stop rule fast enough for 60 users a second on one core; a
//! retrain with model selection ≤ 8× the paper learner's single retrain and ≤ 40 ms; scoring
//! a context ≤ 200 ns with any learner's model.

#![expect(
    clippy::needless_range_loop,
    clippy::unwrap_used,
    reason = "the baseline is deliberately plain index loops; benches may panic on bad fixtures"
)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tactician::domain::context::Context;
use tactician::learn::hyperparams::Hyperparams;
use tactician::learn::learner::LearnerName;
use tactician::learn::network::{Policy, Sample};
use tactician::learn::selection::{SelectionMethod, SelectionSettings, select};
use tactician::learn::split::split_feedback;
use tactician::learn::trainer::train;
use tactician::sim::subjects::{PANEL, run_protocol};

/// The network's parameters as bare arrays, for the baseline.
struct Plain {
    w1: [[f64; 3]; 4],
    b1: [f64; 4],
    w2: [[f64; 4]; 2],
    b2: [f64; 2],
}

impl Plain {
    fn from(p: &Policy) -> Self {
        let v = p.to_vec();
        let mut out = Plain {
            w1: [[0.0; 3]; 4],
            b1: [0.0; 4],
            w2: [[0.0; 4]; 2],
            b2: [0.0; 2],
        };
        for k in 0..4 {
            for i in 0..3 {
                out.w1[k][i] = v[k * 3 + i];
            }
            out.b1[k] = v[12 + k];
        }
        for a in 0..2 {
            for k in 0..4 {
                out.w2[a][k] = v[16 + a * 4 + k];
            }
            out.b2[a] = v[24 + a];
        }
        out
    }

    fn forward(&self, x: &[f64; 3]) -> [f64; 2] {
        let mut h = [0.0; 4];
        for k in 0..4 {
            h[k] = self.b1[k] + self.w1[k][0] * x[0] + self.w1[k][1] * x[1] + self.w1[k][2] * x[2];
        }
        let mut y = [0.0; 2];
        for a in 0..2 {
            let z = self.b2[a]
                + self.w2[a][0] * h[0]
                + self.w2[a][1] * h[1]
                + self.w2[a][2] * h[2]
                + self.w2[a][3] * h[3];
            y[a] = 1.0 / (1.0 + (-z).exp());
        }
        y
    }

    fn step(&mut self, batch: &[Sample], rate: f64) {
        let mut gw1 = [[0.0; 3]; 4];
        let mut gb1 = [0.0; 4];
        let mut gw2 = [[0.0; 4]; 2];
        let mut gb2 = [0.0; 2];
        let scale = 1.0 / batch.len() as f64;
        for s in batch {
            let mut h = [0.0; 4];
            for k in 0..4 {
                h[k] = self.b1[k]
                    + self.w1[k][0] * s.x[0]
                    + self.w1[k][1] * s.x[1]
                    + self.w1[k][2] * s.x[2];
            }
            let a = s.arm;
            let z = self.b2[a]
                + self.w2[a][0] * h[0]
                + self.w2[a][1] * h[1]
                + self.w2[a][2] * h[2]
                + self.w2[a][3] * h[3];
            let y = 1.0 / (1.0 + (-z).exp());
            let dz = s.reward * y * (1.0 - y) * scale;
            gb2[a] += dz;
            for k in 0..4 {
                gw2[a][k] += dz * h[k];
                let dh = dz * self.w2[a][k];
                gb1[k] += dh;
                for i in 0..3 {
                    gw1[k][i] += dh * s.x[i];
                }
            }
        }
        for k in 0..4 {
            for i in 0..3 {
                self.w1[k][i] += rate * gw1[k][i];
            }
            self.b1[k] += rate * gb1[k];
        }
        for a in 0..2 {
            for k in 0..4 {
                self.w2[a][k] += rate * gw2[a][k];
            }
            self.b2[a] += rate * gb2[a];
        }
    }
}

fn batch() -> Vec<Sample> {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let session = run_protocol(&PANEL[0], &mut rng);
    session.feedback[..32]
        .iter()
        .map(|(_, f)| Sample {
            x: f.context.normalised(),
            arm: f.action.index(),
            reward: f.reward.value(),
        })
        .collect()
}

fn forward(c: &mut Criterion) {
    let policy = Policy::init(&mut ChaCha8Rng::seed_from_u64(1));
    let plain = Plain::from(&policy);
    let x = [0.25, 0.6, 0.5];
    let mut g = c.benchmark_group("forward");
    g.bench_function("plain_loop", |b| b.iter(|| plain.forward(black_box(&x))));
    g.bench_function("policy", |b| b.iter(|| policy.forward(black_box(&x))));
    g.finish();
}

fn training_step(c: &mut Criterion) {
    let samples = batch();
    let start = Policy::init(&mut ChaCha8Rng::seed_from_u64(1));
    let mut g = c.benchmark_group("training_step_batch32");
    let mut plain = Plain::from(&start);
    g.bench_function("plain_loop", |b| {
        b.iter(|| plain.step(black_box(&samples), 0.1))
    });
    let mut policy = start;
    g.bench_function("policy", |b| {
        b.iter(|| {
            let grad = policy.gradient(black_box(&samples));
            policy.ascend(&grad, 0.1);
        })
    });
    g.finish();
}

fn full_retrain(c: &mut Criterion) {
    let hp = Hyperparams::default().validate().unwrap();
    let mut g = c.benchmark_group("full_retrain_180_events");
    g.sample_size(30);
    for (i, subject) in PANEL[..3].iter().enumerate() {
        let session = run_protocol(subject, &mut ChaCha8Rng::seed_from_u64(i as u64));
        let (t, v) = split_feedback(&session.feedback, 0.2);
        g.bench_function(subject.name, |b| {
            b.iter(|| train(black_box(&t), &v, &hp, 3).unwrap())
        });
    }
    g.finish();
}

/// A retrain with model selection over every learner against the paper learner's single
/// retrain, on the same 180 events (target: ≤ 8× and ≤ 40 ms median).
fn retrain_with_selection(c: &mut Criterion) {
    let hp = Hyperparams::default().validate().unwrap();
    let cv = SelectionSettings {
        learners: LearnerName::ALL.to_vec(),
        method: SelectionMethod::Cv,
        folds: 5,
        validation_fraction: 0.2,
        hyperparams: hp,
        population_prior: false,
        ensemble_members: 0,
    };
    let mut g = c.benchmark_group("retrain_with_selection_180_events");
    g.sample_size(20);
    for (i, subject) in PANEL[..3].iter().enumerate() {
        let session = run_protocol(subject, &mut ChaCha8Rng::seed_from_u64(i as u64));
        let (t, v) = split_feedback(&session.feedback, 0.2);
        g.bench_function(format!("{}_paper_single", subject.name), |b| {
            b.iter(|| train(black_box(&t), &v, &hp, 3).unwrap())
        });
        g.bench_function(format!("{}_selection_cv", subject.name), |b| {
            b.iter(|| select(black_box(&session.feedback), &cv, 3, None).unwrap())
        });
        // The same retrain with Thompson sampling's 8 members (target: ≤ 3× the above).
        let with_members = SelectionSettings {
            ensemble_members: 8,
            ..cv.clone()
        };
        g.bench_function(format!("{}_selection_cv_ensemble_8", subject.name), |b| {
            b.iter(|| select(black_box(&session.feedback), &with_members, 3, None).unwrap())
        });
    }
    g.finish();
}

/// Scoring one context with each learner's model, trained on a subject's session.
fn model_scores(c: &mut Criterion) {
    let hp = Hyperparams::default().validate().unwrap();
    let session = run_protocol(&PANEL[0], &mut ChaCha8Rng::seed_from_u64(1));
    let context = Context::new([55.0, 32.0, 91.0]).unwrap();
    let mut g = c.benchmark_group("model_scores");
    for learner in LearnerName::ALL {
        let only = SelectionSettings {
            learners: vec![learner],
            method: SelectionMethod::Cv,
            folds: 5,
            validation_fraction: 0.2,
            hyperparams: hp,
            population_prior: false,
            ensemble_members: 0,
        };
        let model = select(&session.feedback, &only, 3, None).unwrap().model;
        g.bench_function(learner.as_str(), |b| {
            b.iter(|| black_box(&model).evaluate(black_box(&context)))
        });
        // A Thompson decision's work: the model's scores and its 8 members' votes
        // (target: ≤ 2 µs).
        let members = SelectionSettings {
            ensemble_members: 8,
            ..only
        };
        let model = select(&session.feedback, &members, 3, None).unwrap().model;
        assert_eq!(model.members(), 8);
        g.bench_function(format!("{}_with_8_members", learner.as_str()), |b| {
            b.iter(|| {
                let x = black_box(&context).normalised();
                (model.evaluate_normalised(&x), model.votes_normalised(&x))
            })
        });
    }
    g.finish();
}

criterion_group!(
    benches,
    forward,
    training_step,
    full_retrain,
    retrain_with_selection,
    model_scores
);
criterion_main!(benches);

//! Criterion benchmarks of the decision path's parts, single-threaded and without HTTP: where
//! a decision's own microseconds go, beside what `benches/load/perf.sh decisions` measures end
//! to end.
//!
//! The policy lookup is measured in a cache of 100 000 users against one of 1 000 in the
//! same run: the small cache fits the CPU's caches, so the difference is what the misses of a
//! large population cost. The decision id (HMAC-SHA-256), the network's outputs and the
//! JSON answer are the rest of a decision's work.

#![expect(clippy::unwrap_used, reason = "benches may panic on bad fixtures")]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tactician::domain::action::Action;
use tactician::domain::context::Context;
use tactician::domain::ids::UserId;
use tactician::domain::policy_source::PolicySource;
use tactician::learn::model::Model;
use tactician::learn::network::Policy;
use tactician::serving::cache::PolicyCache;
use tactician::serving::decide::{Decision, PolicyRef, ScoresBody};
use tactician::serving::decision_id::{DecisionClaims, DecisionKey};
use tactician::serving::exploration::Strategy;
use tactician::store::models::ServedPolicy;

fn users(n: usize) -> Vec<UserId> {
    (1..=n)
        .map(|i| UserId::parse(&format!("user-{i}")).unwrap())
        .collect()
}

/// A warm cache holding a distinct model for each of `users`.
fn cache(users: &[UserId]) -> PolicyCache {
    let cache = PolicyCache::default();
    let mut params = vec![0.1; Policy::PARAMS];
    for (i, user) in users.iter().enumerate() {
        params[0] = i as f64 * 1e-6;
        let policy = Policy::from_slice(&params).unwrap();
        cache.load(
            user,
            ServedPolicy {
                version: 1,
                policy: Model::paper(policy),
            },
        );
    }
    cache.mark_warm();
    cache
}

/// Users in a fixed pseudo-random order (xorshift), as a fleet's queries arrive.
fn order(n: usize, len: usize) -> Vec<usize> {
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % n as u64) as usize
        })
        .collect()
}

fn lookup(c: &mut Criterion) {
    let mut g = c.benchmark_group("policy_lookup");
    for n in [1_000, 100_000] {
        let ids = users(n);
        let cache = cache(&ids);
        let picks = order(n, 1 << 16);
        let mut next = picks.iter().cycle();
        g.bench_function(format!("{n}_users"), |b| {
            b.iter(|| {
                let i = *next.next().unwrap();
                cache.personal(black_box(ids[i].as_str()))
            })
        });
    }
    g.finish();
}

fn decision_parts(c: &mut Criterion) {
    let ids = users(1_000);
    let policy = Policy::from_slice(&[0.1; Policy::PARAMS]).unwrap();
    let context = Context::new([50.0, 20.0, 90.0]).unwrap();
    let key = DecisionKey::new(&[7; 32]).unwrap();
    let claims = DecisionClaims {
        issued_ms: 1_765_000_000_000,
        nonce: 5,
        context,
        action: Action::LaneKeep,
        explored: false,
        propensity: 1.0,
        strategy: Strategy::Greedy,
        constraint: None,
        source: PolicySource::Personal,
        model_version: Some(1),
    };
    let scores = policy.scores(&context);
    let decision = Decision {
        decision_id: key.issue(&ids[0], &claims),
        user_id: ids[0].clone(),
        action: Action::LaneKeep,
        scores: Some(ScoresBody {
            lane_change: scores.lane_change,
            lane_keep: scores.lane_keep,
        }),
        propensity: 1.0,
        explored: false,
        strategy: Strategy::Greedy,
        constrained: false,
        constraint: None,
        policy: PolicyRef {
            source: PolicySource::Personal,
            model_version: Some(1),
        },
    };
    let mut g = c.benchmark_group("decision_parts");
    g.bench_function("scores", |b| {
        b.iter(|| black_box(&policy).scores(black_box(&context)))
    });
    g.bench_function("decision_id", |b| {
        b.iter(|| key.issue(black_box(&ids[7]), black_box(&claims)))
    });
    // The handler's answer (written by hand) against serde's derive, its baseline.
    g.bench_function("json_answer", |b| {
        b.iter(|| {
            tactician::http::json::written(352, |out| {
                tactician::http::json::write_decision(out, black_box(&decision))
            })
            .unwrap()
        })
    });
    g.bench_function("json_answer_serde", |b| {
        b.iter(|| {
            tactician::http::json::written(352, |out| {
                serde_json::to_writer(out, black_box(&decision))
            })
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, lookup, decision_parts);
criterion_main!(benches);

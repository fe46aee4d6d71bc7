use std::collections::HashSet;

use super::*;

#[test]
fn a_thread_keeps_two_deciders_apart_and_one_alone_takes_the_counter_in_order() {
    let a = Nonces::new(1000);
    let b = Nonces::new(5000);
    let (mut from_a, mut from_b) = (Vec::new(), Vec::new());
    for _ in 0..600 {
        from_a.push(a.take());
        from_b.push(b.take());
    }
    // Each decider's take replaces the thread's block, so here every take starts a block
    // of its own: wasteful (only tests run two servers), but never a value twice.
    for (name, values, seed) in [("a", &from_a, 1000), ("b", &from_b, 5000)] {
        let distinct: HashSet<_> = values.iter().collect();
        assert_eq!(distinct.len(), values.len(), "{name}");
        assert!(
            values.iter().all(|v| (v - seed) % NONCES_PER_BLOCK == 0),
            "{name}: each from a fresh block of its own counter"
        );
    }
    let alone = Nonces::new(7);
    let run: Vec<u64> = (0..600).map(|_| alone.take()).collect();
    assert_eq!(
        run,
        (7..607).collect::<Vec<_>>(),
        "one thread: the counter in order"
    );
}

#[test]
fn threads_never_take_the_same_value() {
    let nonces = Arc::new(Nonces::new(u64::MAX - 1000));
    let taken: Vec<Vec<u64>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..4)
            .map(|_| {
                let nonces = Arc::clone(&nonces);
                scope.spawn(move || (0..5000).map(|_| nonces.take()).collect::<Vec<_>>())
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("no panic"))
            .collect()
    });
    let all: Vec<u64> = taken.into_iter().flatten().collect();
    let distinct: HashSet<_> = all.iter().collect();
    assert_eq!(
        distinct.len(),
        20_000,
        "the counter wrapped past u64::MAX too"
    );
}

/// The envelope's property, in process: over random contexts, policies (none, or a network
/// of random weights), strategies and draws, no lane change inside the limits; and with the
/// limits off, the same cases do change lanes there, so the check can fail.
#[test]
fn no_decision_crosses_the_envelope_and_without_it_the_same_cases_would() {
    use rand::{RngExt, SeedableRng};

    use crate::learn::ensemble::Ensemble;
    use crate::learn::model::Model;
    use crate::learn::network::Policy;

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let limits = Envelope::new(25.0, 1.5).unwrap();
    let strategies = [
        Exploration::UNIFORM,
        Exploration::new("epsilon", 0.1, 8, 0.05).unwrap(),
        Exploration::new("epsilon", 1.0, 8, 0.05).unwrap(),
        Exploration::new("thompson", 0.1, 8, 0.05).unwrap(),
    ];
    let mut network = || {
        let weights: Vec<f64> = (0..Policy::PARAMS)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        Model::paper(Policy::from_slice(&weights).unwrap())
    };
    let policies: Vec<Option<Model>> = (0..200)
        .map(|i| {
            (i % 10 != 0).then(|| {
                let model = network();
                if i % 2 == 0 {
                    return model;
                }
                // Half the models carry an ensemble of other random networks.
                let members: Vec<Model> = (0..8).map(|_| network()).collect();
                Model::Ensemble(std::sync::Arc::new(Ensemble::new(model, &members).unwrap()))
            })
        })
        .collect();
    let (mut inside, mut would_change) = (0u32, 0u32);
    for _ in 0..120_000 {
        let speed = if rng.random_bool(0.05) {
            0.0
        } else {
            rng.random_range(0.0..160.0)
        };
        let context = Context::new([
            rng.random_range(0.0..150.0),
            rng.random_range(0.0..100.0),
            speed,
        ])
        .unwrap();
        let policy = &policies[rng.random_range(0..policies.len())];
        let greedy = policy.as_ref().map(|m| m.evaluate(&context).0);
        let votes = policy
            .as_ref()
            .and_then(|m| m.votes_normalised(&context.normalised()));
        let exploration = strategies[rng.random_range(0..strategies.len())];
        let explore = rng.random_bool(0.5);
        let draw: u64 = rng.random();
        let on = DecisionSettings {
            exploration,
            envelope: limits,
        };
        let (choice, constraint) = choose(&on, &context, greedy, votes, explore, draw);
        let Some(limit) = limits.check(&context) else {
            assert_eq!(constraint, None);
            continue;
        };
        inside += 1;
        assert_eq!(
            choice.action,
            Action::LaneKeep,
            "{context:?} {greedy:?} {explore}"
        );
        assert_eq!((choice.propensity, choice.explored), (1.0, false));
        assert_eq!(constraint, Some(limit));
        let off = DecisionSettings {
            exploration,
            envelope: Envelope::OFF,
        };
        let (unconstrained, none) = choose(&off, &context, greedy, votes, explore, draw);
        assert_eq!(none, None);
        would_change += u32::from(unconstrained.action == Action::LaneChange);
    }
    assert!(inside > 20_000, "{inside} cases inside the envelope");
    assert!(
        would_change > inside / 4,
        "without limits only {would_change} of {inside} would change lanes there"
    );
}

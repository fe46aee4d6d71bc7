use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::learn::hyperparams::Hyperparams;
use crate::learn::model::Model;
use crate::learn::split::split_feedback;
use crate::learn::trainer::train;

/// `n` events over the paper's ranges with uniformly random actions, answered by `rule`
/// (true: the user wants a lane change).
fn answered(n: usize, seed: u64, rule: impl Fn([f64; 3]) -> bool) -> Vec<(String, Feedback)> {
    answered_at(n, seed, rule, |rng| {
        [
            rng.random_range(40.0..80.0),
            rng.random_range(10.0..60.0),
            rng.random_range(80.0..100.0),
        ]
    })
}

/// Like [`answered`], on the paper's grid of levels (TABLE II).
fn answered_on_the_grid(
    n: usize,
    seed: u64,
    rule: impl Fn([f64; 3]) -> bool,
) -> Vec<(String, Feedback)> {
    answered_at(n, seed, rule, |rng| {
        std::array::from_fn(|i| {
            let levels = crate::domain::context::FEATURES[i].levels;
            levels[rng.random_range(0..levels.len())]
        })
    })
}

fn answered_at(
    n: usize,
    seed: u64,
    rule: impl Fn([f64; 3]) -> bool,
    context: impl Fn(&mut ChaCha8Rng) -> [f64; 3],
) -> Vec<(String, Feedback)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let values = context(&mut rng);
            let action = if rng.random_bool(0.5) {
                Action::LaneChange
            } else {
                Action::LaneKeep
            };
            let wanted = if rule(values) {
                Action::LaneChange
            } else {
                Action::LaneKeep
            };
            let reward = if action == wanted {
                Reward::Agree
            } else {
                Reward::Disagree
            };
            let feedback = Feedback {
                context: Context::new(values).unwrap(),
                action,
                reward,
                propensity: Some(0.5),
            };
            (format!("event-{seed}-{i}"), feedback)
        })
        .collect()
}

fn settings() -> SelectionSettings {
    SelectionSettings {
        learners: LearnerName::ALL.to_vec(),
        method: SelectionMethod::Cv,
        folds: 5,
        validation_fraction: 0.2,
        hyperparams: Hyperparams::default().validate().unwrap(),
        population_prior: true,
        ensemble_members: 0,
    }
}

#[test]
fn a_conjunction_of_thresholds_picks_a_nonlinear_learner() {
    // Change lanes when the rear gap is large enough and the front gap small enough.
    let mut picked = Vec::new();
    for seed in 0..5 {
        let events = answered(180, seed, |[front, rear, _]| rear > 35.0 && front < 60.0);
        let fitted = select(&events, &settings(), seed, None).unwrap();
        picked.push(fitted.report.learner);
        assert!(
            fitted.report.validation_accuracy > 0.85,
            "{:?}",
            fitted.report
        );
    }
    let nonlinear = picked.iter().filter(|l| **l != LearnerName::Paper).count();
    assert!(nonlinear >= 4, "picked {picked:?}");
}

#[test]
fn a_single_linear_threshold_picks_the_paper_network_by_the_tie_rule() {
    let mut picked = Vec::new();
    for seed in 10..15 {
        let events = answered_on_the_grid(180, seed, |[_, rear, _]| rear > 30.0);
        let fitted = select(&events, &settings(), seed, None).unwrap();
        picked.push(fitted.report.learner);
    }
    let paper = picked.iter().filter(|l| **l == LearnerName::Paper).count();
    assert!(paper >= 4, "picked {picked:?}");
}

#[test]
fn selection_is_deterministic_bit_for_bit() {
    let events = answered(120, 3, |[front, rear, speed]| {
        rear * 3.6 / speed > 1.2 && front < 70.0
    });
    let a = select(&events, &settings(), 42, None).unwrap();
    let b = select(&events, &settings(), 42, None).unwrap();
    assert_eq!(a, b);
    assert_eq!(
        serde_json::to_string(&a.model).unwrap(),
        serde_json::to_string(&b.model).unwrap()
    );
}

#[test]
fn folds_do_not_move_as_data_grows() {
    let ids: Vec<String> = (0..2000).map(|i| format!("e{i}")).collect();
    let few: Vec<usize> = ids[..100].iter().map(|id| fold_of(id, 5)).collect();
    let many: Vec<usize> = ids.iter().map(|id| fold_of(id, 5)).collect();
    assert_eq!(few[..], many[..100]);
    for fold in 0..5 {
        let share = many.iter().filter(|f| **f == fold).count() as f64 / 2000.0;
        assert!((share - 0.2).abs() < 0.03, "fold {fold}: {share}");
    }
}

#[test]
fn the_paper_method_is_todays_trainer_bit_for_bit() {
    let events = answered(180, 7, |[_, rear, speed]| rear > 20.0 + (speed - 80.0));
    let hp = Hyperparams::default().validate().unwrap();
    let selected = select(&events, &SelectionSettings::paper(hp, 0.2), 99, None).unwrap();
    let (training, validation) = split_feedback(&events, 0.2);
    let direct = train(&training, &validation, &hp, 99).unwrap();
    assert_eq!(selected.model, Model::paper(direct.policy));
    assert_eq!(selected.report.steps, direct.report.steps);
    assert_eq!(selected.report.curve, direct.report.curve);
    assert_eq!(
        selected.report.validation_accuracy,
        direct.report.validation_accuracy
    );
    assert_eq!(selected.report.candidates.len(), 1);
}

#[test]
fn under_cv_the_winner_is_refit_on_everything_and_reports_its_cv_accuracy() {
    let events = answered(150, 21, |[front, rear, _]| rear > 35.0 && front < 60.0);
    let settings = SelectionSettings {
        learners: vec![LearnerName::Additive],
        ..settings()
    };
    let fitted = select(&events, &settings, 1, None).unwrap();
    let winner = fitted
        .report
        .candidates
        .iter()
        .find(|c| c.strength == Some(fitted_strength(&fitted, &events, &settings)))
        .unwrap();
    assert_eq!(Some(fitted.report.validation_accuracy), winner.cv_accuracy);
    assert_eq!(fitted.report.candidates.len(), 3);
    assert_eq!(fitted.report.selection, SelectionMethod::Cv);
}

/// The strength whose fit on all events (along the regularisation path) is the model.
fn fitted_strength(
    fitted: &Fitted,
    events: &[(String, Feedback)],
    settings: &SelectionSettings,
) -> f64 {
    let all: Vec<Feedback> = events.iter().map(|(_, f)| *f).collect();
    let learner = LearnerName::Additive.learner();
    let path = learner.fit_path(&all, &[], &settings.hyperparams, 1);
    learner
        .strengths()
        .iter()
        .zip(path)
        .find(|(_, f)| f.as_ref().is_ok_and(|f| f.model == fitted.model))
        .and_then(|(s, _)| *s)
        .expect("the selected model is one strength's fit on all events")
}

#[test]
fn a_costly_learner_that_cannot_be_chosen_stops_early_and_is_not_chosen() {
    let events = answered(180, 31, |[front, rear, _]| rear > 35.0 && front < 60.0);
    let fitted = select(&events, &settings(), 5, None).unwrap();
    let paper = fitted
        .report
        .candidates
        .iter()
        .find(|c| c.learner == LearnerName::Paper)
        .unwrap();
    assert!(paper.folds < 5, "{:?}", fitted.report.candidates);
    assert_ne!(fitted.report.learner, LearnerName::Paper);
    // Scored on every fold it would indeed have been out of reach.
    let alone = SelectionSettings {
        learners: vec![LearnerName::Paper],
        ..settings()
    };
    let full = select(&events, &alone, 5, None).unwrap().report.candidates[0];
    assert_eq!(full.folds, 5);
    let best = fitted
        .report
        .candidates
        .iter()
        .filter(|c| c.folds == 5)
        .max_by(|a, b| a.cv_accuracy.partial_cmp(&b.cv_accuracy).unwrap())
        .unwrap();
    let floor = best.cv_accuracy.unwrap() - best.standard_error.unwrap();
    assert!(
        full.cv_accuracy.unwrap() < floor,
        "{full:?} vs floor {floor}"
    );
}

fn scored(parameters: usize, strength: Option<f64>, accuracy: f64, se: f64) -> Scored {
    Scored {
        score: CandidateScore {
            learner: LearnerName::Paper,
            strength,
            cv_accuracy: Some(accuracy),
            standard_error: Some(se),
            folds: 5,
            off_policy: None,
        },
        parameters,
        complete: true,
        fitted: None,
        held_out: Vec::new(),
    }
}

#[test]
fn the_one_standard_error_rule_prefers_fewer_parameters_then_stronger_regularisation() {
    // The best (0.90 ± 0.03) lets in everything at 0.87 or above.
    let candidates = [
        scored(48, Some(1.0), 0.90, 0.03),
        scored(26, None, 0.86, 0.02),
        scored(27, Some(0.1), 0.88, 0.02),
        scored(27, Some(10.0), 0.87, 0.02),
    ];
    assert_eq!(one_standard_error(&candidates), Some(3));
    let tight = [
        scored(48, Some(1.0), 0.90, 0.0),
        scored(26, None, 0.89, 0.0),
    ];
    assert_eq!(one_standard_error(&tight), Some(0));
    assert_eq!(one_standard_error(&[]), None);
}

/// The share of `n` fresh contexts over the paper's ranges on which `model` follows `rule`.
fn agreement(model: &Model, rule: impl Fn([f64; 3]) -> bool, seed: u64) -> f64 {
    let fresh = answered(2000, seed, &rule);
    let hits = fresh
        .iter()
        .filter(|(_, f)| {
            (model.decide(&f.context) == Action::LaneChange) == rule(f.context.values())
        })
        .count();
    hits as f64 / fresh.len() as f64
}

#[test]
fn at_twenty_events_the_prior_serves_a_new_user_no_worse_than_the_population() {
    // A population of similar drivers: a rear-gap threshold between 25 and 40 m and a
    // front-gap one between 55 and 70 m. The logistic learners only: the paper's trainer at
    // 20 events often runs to its step cap, slow in a debug build and beside the point here.
    let rule = |t: u64| {
        let rear = 25.0 + (t % 7) as f64 * 2.5;
        let front = 55.0 + (t % 5) as f64 * 3.75;
        move |[f, r, _]: [f64; 3]| r > rear && f < front
    };
    let pooled: Vec<(String, Feedback)> = (0..30)
        .flat_map(|u| answered(60, 1000 + u, rule(u)))
        .collect();
    let logistic = SelectionSettings {
        learners: vec![LearnerName::Additive, LearnerName::Grid],
        ..settings()
    };
    let population = select(&pooled, &logistic, 8, None).unwrap().model;
    let prior = Prior {
        model: population.clone(),
        version: 3,
    };
    let (mut with_prior, mut alone, mut pooled_only, mut weighted) = (0.0, 0.0, 0.0, 0);
    for user in 0..12 {
        let events = answered(20, 5000 + user, rule(user + 3));
        let blended = select(&events, &logistic, user, Some(&prior)).unwrap();
        let personal = select(&events, &logistic, user, None).unwrap();
        let record = blended.report.prior.as_ref().expect("a prior was offered");
        assert_eq!(record.population_version, 3);
        weighted += usize::from(record.events > 0.0);
        with_prior += agreement(&blended.model, rule(user + 3), 77 + user);
        alone += agreement(&personal.model, rule(user + 3), 77 + user);
        pooled_only += agreement(&population, rule(user + 3), 77 + user);
    }
    let (with_prior, alone, pooled_only) = (with_prior / 12.0, alone / 12.0, pooled_only / 12.0);
    assert!(
        weighted >= 9,
        "the prior counted for something in {weighted} of 12 users"
    );
    assert!(
        with_prior >= pooled_only - 0.01 && with_prior > alone,
        "with the prior {with_prior:.3}, alone {alone:.3}, the population {pooled_only:.3}"
    );
}

#[test]
fn a_prior_is_frozen_into_the_model_and_switched_off_by_the_setting() {
    let events = answered(60, 4, |[_, rear, _]| rear > 30.0);
    let population = select(
        &answered(300, 9, |[_, rear, _]| rear > 32.0),
        &settings(),
        1,
        None,
    )
    .unwrap()
    .model;
    let prior = Prior {
        model: population,
        version: 12,
    };
    let off = SelectionSettings {
        population_prior: false,
        ensemble_members: 0,
        ..settings()
    };
    let unblended = select(&events, &off, 2, Some(&prior)).unwrap();
    assert!(unblended.report.prior.is_none());
    assert!(!matches!(unblended.model, Model::Blend(_)));
    let blended = select(&events, &settings(), 2, Some(&prior)).unwrap();
    let record = blended.report.prior.clone().unwrap();
    assert_eq!(record.candidates.len(), PRIOR_EVENTS.len());
    match &blended.model {
        Model::Blend(b) => {
            assert_eq!(b.population, prior.model);
            assert_eq!(b.population_version, 12);
            assert_eq!(b.weight, 60.0 / (60.0 + record.events));
        }
        other => assert_eq!(record.events, 0.0, "{other:?}"),
    }
    let best = record
        .candidates
        .iter()
        .map(|c| c.cv_accuracy)
        .fold(0.0, f64::max);
    assert_eq!(blended.report.validation_accuracy, best);
}

#[test]
fn the_race_bound_is_the_wilson_upper_bound_at_two_standard_errors() {
    use super::scoring::wilson_upper;
    // 29 of 36 right (0.806): the bound solves (p̂ − p)² = 4·p(1 − p)/36 for its upper root.
    let upper = wilson_upper(29, 36);
    let p_hat = 29.0 / 36.0;
    assert!(((p_hat - upper).powi(2) - 4.0 * upper * (1.0 - upper) / 36.0).abs() < 1e-12);
    assert!(upper > p_hat && upper < 0.92, "{upper}");
    assert_eq!(wilson_upper(36, 36), 1.0);
    assert!(wilson_upper(0, 36) > 0.0);
    assert_eq!(wilson_upper(0, 0), 1.0);
    // More answers at the same accuracy, a tighter bound.
    assert!(wilson_upper(116, 144) < upper);
}

#[test]
fn members_are_bootstrap_refits_of_the_winner_beside_the_same_published_model() {
    let rule = |[front, rear, _]: [f64; 3]| rear > 35.0 && front < 60.0;
    for (seed, n) in [(40, 180), (41, 24)] {
        let events = answered(n, seed, rule);
        let alone = select(&events, &settings(), seed, None).unwrap();
        let with = SelectionSettings {
            ensemble_members: 8,
            ..settings()
        };
        let fitted = select(&events, &with, seed, None).unwrap();
        assert_eq!(fitted.model.members(), 8, "{n} events");
        // The greedy model and its figures are the ones selection publishes without members.
        assert_eq!(fitted.model.greedy(), &alone.model);
        assert_eq!(fitted.report, alone.report);
        assert_eq!(select(&events, &with, seed, None).unwrap(), fitted);
        // Members are of the winner's learner, and differ from each other.
        let Model::Ensemble(e) = &fitted.model else {
            panic!("no ensemble")
        };
        let params: Vec<&[f32]> = e.member_params().collect();
        assert_eq!(params[0].len(), alone.model.parameters());
        assert!(params.windows(2).any(|w| w[0] != w[1]));
        // The fewer the events, the more the members disagree somewhere.
        let split = (0..2_000)
            .map(|i| {
                let x = [(i % 40) as f64 / 40.0, (i / 40) as f64 / 50.0, 0.5];
                fitted.model.votes_normalised(&x).unwrap().lane_change
            })
            .filter(|v| *v != 0 && *v != 8)
            .count();
        assert!(split > 0, "{n} events: members never disagree");
    }
}

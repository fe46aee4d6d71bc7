//! Each documented body type and its explanation accept exactly the same bodies: bodies
//! drawn from every field's valid and invalid values, nulls, missing and unknown fields.

use proptest::prelude::*;
use serde_json::{Value, json};

use super::RequestBody;
use crate::http::decisions::{BatchRequest, DecisionRequest, MAX_BATCH};
use crate::http::feedback::{DemonstrationRequest, FeedbackRequest};
use crate::http::tokens::TokenRequest;

/// A field's values: those valid on their own, and those that are not.
type Values = (Vec<Value>, Vec<Value>);

fn contexts() -> Values {
    let valid = vec![
        json!({"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90}),
        json!({"front_gap_m": 0.5, "rear_gap_m": 0, "rear_speed_kph": 400}),
    ];
    let invalid = vec![
        json!({"front_gap_m": 50, "rear_gap_m": -1, "rear_speed_kph": 90}),
        json!({"front_gap_m": 50, "rear_gap_m": 30}),
        json!({"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90, "lane": 2}),
        json!({"front_gap_m": "50", "rear_gap_m": 30, "rear_speed_kph": 90}),
        json!({"front_gap_m": null, "rear_gap_m": 30, "rear_speed_kph": 90}),
        json!([50, 30, 90]),
        json!(50),
    ];
    (valid, invalid)
}

fn ids() -> Values {
    let valid = vec![json!("e1"), json!("car-7:trip_2.a"), json!("a".repeat(128))];
    let invalid = vec![
        json!("a".repeat(129)),
        json!(""),
        json!("a b"),
        json!("ü"),
        json!(7),
    ];
    (valid, invalid)
}

fn rewards() -> Values {
    let valid = vec![json!(1), json!(-1), json!(1.0), json!(-1.0)];
    let invalid = vec![json!(0), json!(2), json!(0.5), json!("1"), json!(true)];
    (valid, invalid)
}

fn actions() -> Values {
    (
        vec![json!("lane_keep"), json!("lane_change")],
        vec![json!("left"), json!(1)],
    )
}

fn times() -> Values {
    (
        vec![
            json!("2026-12-13T20:25:24Z"),
            json!("2026-12-13T21:25:24.5+01:00"),
        ],
        vec![json!("2026-13-01T00:00:00Z"), json!("yesterday"), json!(5)],
    )
}

fn booleans() -> Values {
    (
        vec![json!(true), json!(false)],
        vec![json!("yes"), json!(1)],
    )
}

/// An object with each field absent, `null`, valid (most often) or invalid, sometimes an
/// unknown field too; now and then no object at all.
fn bodies(fields: Vec<(&'static str, Values)>) -> BoxedStrategy<Value> {
    let members: Vec<BoxedStrategy<Option<(&'static str, Value)>>> = fields
        .into_iter()
        .map(|(name, (valid, invalid))| {
            prop_oneof![
                2 => Just(None),
                1 => Just(Some((name, Value::Null))),
                8 => prop::sample::select(valid).prop_map(move |v| Some((name, v))),
                1 => prop::sample::select(invalid).prop_map(move |v| Some((name, v))),
            ]
            .boxed()
        })
        .collect();
    let object =
        (members, prop::option::weighted(0.1, Just("extra"))).prop_map(|(members, extra)| {
            let mut map = serde_json::Map::new();
            for (name, value) in members.into_iter().flatten() {
                map.insert(name.to_string(), value);
            }
            if let Some(name) = extra {
                map.insert(name.to_string(), json!(1));
            }
            Value::Object(map)
        });
    prop_oneof![
        20 => object,
        1 => prop::sample::select(vec![json!([]), json!("body"), json!(null), json!(3)]),
    ]
    .boxed()
}

fn decision_bodies() -> BoxedStrategy<Value> {
    bodies(vec![("context", contexts()), ("explore", booleans())])
}

fn batch_bodies() -> BoxedStrategy<Value> {
    let query = bodies(vec![
        ("user_id", ids()),
        ("context", contexts()),
        ("explore", booleans()),
    ]);
    let queries = prop_oneof![
        6 => prop::collection::vec(query, 0..4).prop_map(Value::Array),
        1 => prop::sample::select(vec![json!({}), json!("all"), json!(null)]),
    ];
    (queries, prop::option::weighted(0.1, Just("extra")))
        .prop_map(|(queries, extra)| {
            let mut body = json!({"queries": queries});
            if let Some(name) = extra {
                body[name] = json!(1);
            }
            body
        })
        .boxed()
}

fn feedback_bodies() -> BoxedStrategy<Value> {
    bodies(vec![
        ("reward", rewards()),
        (
            "decision_id",
            (vec![json!("AQAAAZ"), json!("")], vec![json!(5)]),
        ),
        ("context", contexts()),
        ("action", actions()),
        ("event_id", ids()),
        ("occurred_at", times()),
    ])
}

fn demonstration_bodies() -> BoxedStrategy<Value> {
    bodies(vec![
        ("context", contexts()),
        ("action", actions()),
        ("event_id", ids()),
        ("occurred_at", times()),
    ])
}

fn token_bodies() -> BoxedStrategy<Value> {
    bodies(vec![
        (
            "role",
            (
                vec![json!("admin"), json!("hmi"), json!("fleet")],
                vec![json!("root"), json!(1)],
            ),
        ),
        ("user_id", ids()),
        (
            "name",
            (
                vec![json!("ops"), json!(""), json!("x".repeat(200))],
                vec![json!("x".repeat(201)), json!("a\u{1b}b"), json!(5)],
            ),
        ),
    ])
}

/// `T` parses `body` exactly when its explanation finds nothing wrong with it.
fn agree<T: RequestBody>(body: &Value) -> Result<(), TestCaseError> {
    let bytes = serde_json::to_vec(body).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let parsed = T::parse(&bytes).is_ok();
    let explained = T::explain(body);
    prop_assert_eq!(
        parsed,
        explained.is_empty(),
        "body {} parsed: {}, explained: {:?}",
        body,
        parsed,
        explained
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn the_decision_body_and_its_explanation_agree(body in decision_bodies()) {
        agree::<DecisionRequest>(&body)?;
    }

    #[test]
    fn the_batch_body_and_its_explanation_agree(body in batch_bodies()) {
        agree::<BatchRequest>(&body)?;
    }

    #[test]
    fn the_feedback_body_and_its_explanation_agree(body in feedback_bodies()) {
        agree::<FeedbackRequest>(&body)?;
    }

    #[test]
    fn the_demonstration_body_and_its_explanation_agree(body in demonstration_bodies()) {
        agree::<DemonstrationRequest>(&body)?;
    }

    #[test]
    fn the_token_body_and_its_explanation_agree(body in token_bodies()) {
        agree::<TokenRequest>(&body)?;
    }
}

/// The drawn batches are short; the limit is checked at its edge.
#[test]
fn a_batch_over_the_limit_is_refused_by_both() {
    let query = json!({"user_id": "u", "context": {"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90}});
    for (n, ok) in [(MAX_BATCH, true), (MAX_BATCH + 1, false)] {
        let body = json!({ "queries": vec![query.clone(); n] });
        agree::<BatchRequest>(&body).unwrap();
        let bytes = serde_json::to_vec(&body).unwrap();
        assert_eq!(BatchRequest::parse(&bytes).is_ok(), ok);
    }
}

/// The strategies do reach both verdicts for every body type, so the agreement above is not
/// won by bodies that are all valid or all invalid.
#[test]
fn the_drawn_bodies_include_valid_and_invalid_ones() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    type Kind = (&'static str, BoxedStrategy<Value>, fn(&[u8]) -> bool);
    let kinds: [Kind; 5] = [
        ("decision", decision_bodies(), |b| {
            DecisionRequest::parse(b).is_ok()
        }),
        ("batch", batch_bodies(), |b| BatchRequest::parse(b).is_ok()),
        ("feedback", feedback_bodies(), |b| {
            FeedbackRequest::parse(b).is_ok()
        }),
        ("demonstration", demonstration_bodies(), |b| {
            DemonstrationRequest::parse(b).is_ok()
        }),
        ("token", token_bodies(), |b| TokenRequest::parse(b).is_ok()),
    ];
    for (name, strategy, parses) in kinds {
        let (mut valid, mut invalid) = (0, 0);
        for _ in 0..500 {
            let body = strategy.new_tree(&mut runner).unwrap().current();
            if parses(&serde_json::to_vec(&body).unwrap()) {
                valid += 1;
            } else {
                invalid += 1;
            }
        }
        assert!(
            valid >= 10 && invalid >= 10,
            "{name}: {valid} valid, {invalid} invalid"
        );
    }
}

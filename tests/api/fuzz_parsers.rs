//! Property tests on the request parsers, through the real server: arbitrary bytes and JSON
//! values (including objects made of our own field names) never produce a 5xx or a panic,
//! and every refusal is a 4xx problem+json.

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::{Map, Value};

use crate::helpers::spawn_app;

const ROUTES: [&str; 5] = [
    "/v1/users/p/decisions",
    "/v1/decisions/batch",
    "/v1/users/p/feedback",
    "/v1/users/p/demonstrations",
    "/v1/tokens",
];

const FIELDS: [&str; 14] = [
    "context",
    "explore",
    "queries",
    "user_id",
    "reward",
    "event_id",
    "decision_id",
    "action",
    "occurred_at",
    "front_gap_m",
    "rear_gap_m",
    "rear_speed_kph",
    "role",
    "name",
];

fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        (-2000.0..2000.0f64).prop_map(Value::from),
        prop_oneof![Just(1.0f64), Just(-1.0), Just(0.0), Just(1e308)].prop_map(Value::from),
        "[a-z_:.-]{0,12}".prop_map(Value::String),
        prop_oneof![
            Just("lane_change"),
            Just("lane_keep"),
            Just("2026-12-13T20:00:00Z"),
            Just("hmi")
        ]
        .prop_map(|s| Value::String(s.into())),
    ];
    leaf.prop_recursive(4, 48, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::vec((prop::sample::select(&FIELDS[..]), inner), 0..6).prop_map(
                |kv| {
                    Value::Object(
                        kv.into_iter()
                            .map(|(k, v)| (k.to_string(), v))
                            .collect::<Map<_, _>>(),
                    )
                }
            ),
        ]
    })
}

fn body() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        json_value().prop_map(|v| serde_json::to_vec(&v).unwrap()),
        prop::collection::vec(any::<u8>(), 0..256),
    ]
}

#[test]
fn arbitrary_bodies_get_a_2xx_or_a_4xx_problem_never_a_5xx() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let app = rt.block_on(spawn_app());
    let mut runner = TestRunner::new(Config {
        cases: 400,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(
            &(prop::sample::select(&ROUTES[..]), body()),
            |(route, bytes)| {
                let (status, content_type, _) =
                    rt.block_on(app.post_raw(route, "application/json", bytes));
                prop_assert!(!status.is_server_error(), "{route}: {status}");
                if status.is_client_error() {
                    prop_assert_eq!(content_type, "application/problem+json");
                } else {
                    prop_assert!(status.is_success(), "{route}: {status}");
                }
                Ok(())
            },
        )
        .unwrap();
}

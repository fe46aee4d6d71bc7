use super::*;

#[test]
fn the_batch_wait_is_at_most_a_second() {
    let wait = |v: &str| {
        ServeArgs::parse_from(["tactician", "--write-batch-wait-ms", v])
            .map(|a| a.write_batch_wait_ms)
    };
    assert_eq!(ServeArgs::defaults().write_batch_wait_ms, 10);
    assert_eq!(wait("0").ok(), Some(0));
    assert_eq!(wait("1000").ok(), Some(1000));
    let refused = wait("1001")
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(refused.contains("--write-batch-wait-ms"), "{refused}");
}

#[test]
fn settings_in_seconds_or_ms_saturate_instead_of_wrapping() {
    assert_eq!(secs_as_millis(86_400), 86_400_000);
    assert_eq!(secs_as_millis(u64::MAX), i64::MAX);
    assert_eq!(millis(u64::MAX), i64::MAX);
    let args = ServeArgs::parse_from([
        "tactician",
        "--retrain-max-delay-ms",
        "18446744073709551615",
    ]);
    let worker = args.expect("parses").worker().expect("valid");
    assert_eq!(worker.timing.max_delay_ms, i64::MAX);
}

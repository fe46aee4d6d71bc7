//! `tactician reproduce` keeps reproducing the paper bit for bit: its JSON for two seeds is
//! pinned in `tests/golden/reproduce-seeds-2.json`. New keys may be added to the output;
//! every key of the pinned file keeps its value exactly.

use serde_json::Value;

/// Every key of `pinned` is in `got` with the same value (floats compared exactly); `got`
/// may have more keys. The first difference, by its JSON pointer.
fn covers(pinned: &Value, got: &Value, pointer: &str) -> Result<(), String> {
    match (pinned, got) {
        (Value::Object(p), Value::Object(g)) => p.iter().try_for_each(|(key, value)| {
            let at = format!("{pointer}/{key}");
            let found = g.get(key).ok_or_else(|| format!("{at} is missing"))?;
            covers(value, found, &at)
        }),
        (Value::Array(p), Value::Array(g)) if p.len() == g.len() => p
            .iter()
            .zip(g)
            .enumerate()
            .try_for_each(|(i, (p, g))| covers(p, g, &format!("{pointer}/{i}"))),
        (p, g) if p == g => Ok(()),
        (p, g) => Err(format!("{pointer}: pinned {p}, got {g}")),
    }
}

#[test]
fn reproduce_for_two_seeds_gives_the_pinned_output() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args(["reproduce", "--seeds", "2", "--format", "json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    let pinned: Value =
        serde_json::from_str(include_str!("../golden/reproduce-seeds-2.json")).unwrap();
    covers(&pinned, &got, "").unwrap();
}

#[test]
fn the_comparison_finds_a_changed_value_and_a_missing_key() {
    let pinned: Value = serde_json::json!({"a": [1.0, {"b": 0.5}], "c": true});
    let more: Value = serde_json::json!({"a": [1.0, {"b": 0.5, "new": 1}], "c": true, "d": 2});
    assert!(covers(&pinned, &more, "").is_ok());
    let changed: Value = serde_json::json!({"a": [1.0, {"b": 0.5000000000000001}], "c": true});
    assert_eq!(
        covers(&pinned, &changed, "").unwrap_err(),
        "/a/1/b: pinned 0.5, got 0.5000000000000001"
    );
    let missing: Value = serde_json::json!({"a": [1.0, {"b": 0.5}]});
    assert_eq!(covers(&pinned, &missing, "").unwrap_err(), "/c is missing");
}

#[test]
fn the_envelope_limits_are_refused_outside_the_online_protocol() {
    for args in [
        &["reproduce", "--seeds", "1", "--min-rear-gap-m", "10"][..],
        &[
            "reproduce",
            "--protocol",
            "drift",
            "--min-rear-time-gap-s",
            "1",
        ][..],
        &["reproduce", "--protocol", "online", "--min-rear-gap-m=-1"][..],
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactician"))
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("--min-rear-gap-m") || stderr.contains("--min-rear-time-gap-s"),
            "{args:?}: {stderr}"
        );
        assert!(out.stdout.is_empty(), "{args:?}: nothing is reproduced");
    }
}

//! JSON response bodies written into a buffer sized up front, and decisions written by hand.
//!
//! axum's `Json` starts from 128 bytes and grows by reallocating; a decision is about 330
//! bytes and a batch of them a multiple, so the hot answers ask for their size once.
//!
//! A decision is the answer served most, and serde's derive spends most of its time on it
//! escaping field names and ids that never need escaping, so [`write_decision`] writes the
//! same bytes directly; a test holds it to serde_json's output for any decision.

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use crate::serving::decide::Decision;

/// A `200` JSON answer of what `write` writes into a buffer of `capacity` bytes.
pub fn written(
    capacity: usize,
    write: impl FnOnce(&mut Vec<u8>) -> Result<(), serde_json::Error>,
) -> Result<Response, ApiError> {
    let mut body = Vec::with_capacity(capacity);
    write(&mut body).map_err(|e| ApiError::Internal(format!("encoding the answer: {e}")))?;
    let mut response = body.into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    Ok(response)
}

/// Appends `d` as JSON, byte for byte what `serde_json::to_writer(out, d)` writes.
pub fn write_decision(out: &mut Vec<u8>, d: &Decision) -> Result<(), serde_json::Error> {
    out.extend_from_slice(b"{\"decision_id\":");
    string(out, &d.decision_id)?;
    out.extend_from_slice(b",\"user_id\":");
    string(out, d.user_id.as_str())?;
    out.extend_from_slice(b",\"action\":\"");
    out.extend_from_slice(d.action.as_str().as_bytes());
    out.extend_from_slice(b"\",\"scores\":");
    match &d.scores {
        Some(s) => {
            out.extend_from_slice(b"{\"lane_change\":");
            serde_json::to_writer(&mut *out, &s.lane_change)?;
            out.extend_from_slice(b",\"lane_keep\":");
            serde_json::to_writer(&mut *out, &s.lane_keep)?;
            out.push(b'}');
        }
        None => out.extend_from_slice(b"null"),
    }
    out.extend_from_slice(b",\"propensity\":");
    serde_json::to_writer(&mut *out, &d.propensity)?;
    out.extend_from_slice(if d.explored {
        b",\"explored\":true,\"strategy\":\""
    } else {
        b",\"explored\":false,\"strategy\":\""
    });
    out.extend_from_slice(d.strategy.as_str().as_bytes());
    out.extend_from_slice(if d.constrained {
        b"\",\"constrained\":true,\"constraint\":"
    } else {
        b"\",\"constrained\":false,\"constraint\":"
    });
    match d.constraint {
        Some(c) => {
            out.push(b'"');
            out.extend_from_slice(c.as_str().as_bytes());
            out.push(b'"');
        }
        None => out.extend_from_slice(b"null"),
    }
    out.extend_from_slice(b",\"policy\":{\"source\":\"");
    out.extend_from_slice(d.policy.source.as_str().as_bytes());
    out.extend_from_slice(b"\",\"model_version\":");
    match d.policy.model_version {
        Some(v) => serde_json::to_writer(&mut *out, &v)?,
        None => out.extend_from_slice(b"null"),
    }
    out.extend_from_slice(b"}}");
    Ok(())
}

/// Appends a batch's answer: what `BatchResponse { decisions }` serialises to.
pub fn write_batch(out: &mut Vec<u8>, decisions: &[Decision]) -> Result<(), serde_json::Error> {
    out.extend_from_slice(b"{\"decisions\":[");
    for (i, decision) in decisions.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        write_decision(out, decision)?;
    }
    out.extend_from_slice(b"]}");
    Ok(())
}

/// A JSON string: as it is when nothing in it needs escaping (ids never do), else through
/// serde_json.
fn string(out: &mut Vec<u8>, s: &str) -> Result<(), serde_json::Error> {
    // A fold rather than `all`: without the early exit the check runs on whole vectors.
    let plain = s.bytes().fold(true, |plain, b| {
        plain & (b >= 0x20) & (b != b'"') & (b != b'\\')
    });
    if plain {
        out.push(b'"');
        out.extend_from_slice(s.as_bytes());
        out.push(b'"');
        Ok(())
    } else {
        serde_json::to_writer(out, s)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::domain::action::Action;
    use crate::domain::ids::UserId;
    use crate::domain::policy_source::PolicySource;
    use crate::serving::decide::{PolicyRef, ScoresBody};
    use crate::serving::envelope::Constraint;
    // proptest's `Strategy` is the generator trait.
    use crate::serving::exploration::Strategy as Chosen;

    fn float() -> impl Strategy<Value = f64> {
        prop_oneof![
            0.0..=1.0f64,
            any::<f64>().prop_filter("finite", |x| x.is_finite()),
            Just(0.5),
            Just(1.0),
            Just(-0.0),
            Just(1e-300),
        ]
    }

    fn decision() -> impl Strategy<Value = Decision> {
        (
            // Issued ids, and any text at all for the fallback.
            prop_oneof!["[A-Za-z0-9_-]{88}", any::<String>()],
            // Ids as the API takes them: never dots only.
            "[A-Za-z0-9_:-][A-Za-z0-9._:-]{0,127}",
            any::<bool>(),
            proptest::option::of((float(), float())),
            float(),
            any::<bool>(),
            0..3usize,
            proptest::option::of(any::<i64>()),
            (
                0..4usize,
                any::<bool>(),
                proptest::option::of(any::<bool>()),
            ),
        )
            .prop_map(
                |(id, user, change, scores, propensity, explored, source, version, how)| Decision {
                    decision_id: id,
                    user_id: UserId::parse(&user).expect("the pattern is the id alphabet"),
                    action: if change {
                        Action::LaneChange
                    } else {
                        Action::LaneKeep
                    },
                    scores: scores.map(|(lane_change, lane_keep)| ScoresBody {
                        lane_change,
                        lane_keep,
                    }),
                    propensity,
                    explored,
                    strategy: [
                        Chosen::Greedy,
                        Chosen::Uniform,
                        Chosen::Epsilon,
                        Chosen::Thompson,
                    ][how.0],
                    constrained: how.1,
                    constraint: how.2.map(|gap| {
                        if gap {
                            Constraint::MinRearGapM
                        } else {
                            Constraint::MinRearTimeGapS
                        }
                    }),
                    policy: PolicyRef {
                        source: [
                            PolicySource::Personal,
                            PolicySource::Population,
                            PolicySource::Default,
                        ][source],
                        model_version: version,
                    },
                },
            )
    }

    proptest! {
        #[test]
        fn a_decision_is_written_as_serde_json_writes_it(d in decision()) {
            let mut ours = Vec::new();
            write_decision(&mut ours, &d).expect("writes into memory");
            let theirs = serde_json::to_vec(&d).expect("serialises");
            prop_assert_eq!(String::from_utf8_lossy(&ours), String::from_utf8_lossy(&theirs));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn a_batch_is_written_as_serde_json_writes_it(
            decisions in proptest::collection::vec(decision(), 0..4)
        ) {
            let mut ours = Vec::new();
            write_batch(&mut ours, &decisions).expect("writes into memory");
            let batch = crate::http::decisions::BatchResponse { decisions };
            let theirs = serde_json::to_vec(&batch).expect("serialises");
            prop_assert_eq!(String::from_utf8_lossy(&ours), String::from_utf8_lossy(&theirs));
        }
    }

    #[test]
    fn a_string_that_needs_escaping_is_escaped() {
        let mut out = Vec::new();
        string(&mut out, "a\"b\\c\u{1}").expect("writes into memory");
        assert_eq!(out, br#""a\"b\\c\u0001""#);
    }
}

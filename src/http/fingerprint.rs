//! What tells a retry from a conflict: a hash of the fields the client sent, in a fixed
//! order, stored with the event. The same event id with the same hash is a retry (`200`),
//! with another one a conflict (`409`).

use sha2::{Digest, Sha256};

use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::timestamp::Timestamp;

/// Hash of the fields the client sent, in a fixed order.
fn fingerprint(parts: &[Option<String>]) -> [u8; 32] {
    let mut h = Sha256::new();
    for p in parts {
        match p {
            Some(s) => {
                h.update([1]);
                h.update((s.len() as u64).to_be_bytes());
                h.update(s.as_bytes());
            }
            None => h.update([0]),
        }
    }
    h.finalize().into()
}

/// A context as fingerprinted; `legacy` writes its zeros as -0, as events whose context
/// held a -0 were fingerprinted before -0 was stored as 0.
fn context_text(c: &Context, legacy: bool) -> String {
    c.values()
        .map(|v| if legacy && v == 0.0 { -0.0f64 } else { v })
        .map(|v| v.to_bits().to_string())
        .join(",")
}

/// The fingerprints of a feedback event's fields as the client sent them.
pub fn feedback_fingerprints(
    reward: Reward,
    decision_id: Option<&str>,
    given: Option<(Context, Action)>,
    occurred_at: Option<Timestamp>,
) -> ([u8; 32], Option<[u8; 32]>) {
    fingerprints(given.as_ref().map(|(c, _)| c), |c| {
        vec![
            Some(reward.as_i64().to_string()),
            decision_id.map(str::to_string),
            c,
            given.map(|(_, a)| a.as_str().to_string()),
            occurred_at.map(|t| t.to_rfc3339()),
        ]
    })
}

/// The fingerprint of the fields `parts` gives for a context text, and the legacy one when
/// the context holds a zero.
pub fn fingerprints(
    context: Option<&Context>,
    parts: impl Fn(Option<String>) -> Vec<Option<String>>,
) -> ([u8; 32], Option<[u8; 32]>) {
    let current = fingerprint(&parts(context.map(|c| context_text(c, false))));
    let legacy = context
        .filter(|c| c.values().contains(&0.0))
        .map(|c| fingerprint(&parts(Some(context_text(c, true)))));
    (current, legacy)
}

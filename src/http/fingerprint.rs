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

/// A context as fingerprinted, the zeros whose bits are set in `minus` written as -0: events
/// whose context held a -0 were fingerprinted so before -0 was stored as 0.
fn context_text(c: &Context, minus: u32) -> String {
    let mut zero = 0;
    c.values()
        .map(|v| {
            if v != 0.0 {
                return v;
            }
            zero += 1;
            if minus & (1 << (zero - 1)) != 0 {
                -0.0f64
            } else {
                v
            }
        })
        .map(|v| v.to_bits().to_string())
        .join(",")
}

/// The fingerprints of a feedback event's fields as the client sent them.
pub fn feedback_fingerprints(
    reward: Reward,
    decision_id: Option<&str>,
    given: Option<(Context, Action)>,
    occurred_at: Option<Timestamp>,
) -> ([u8; 32], Vec<[u8; 32]>) {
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

/// The fingerprint of the fields `parts` gives for a context text, and the legacy ones: one
/// for each way of signing the context's zeros (at most 7 for 3 zeros) but all positive.
pub fn fingerprints(
    context: Option<&Context>,
    parts: impl Fn(Option<String>) -> Vec<Option<String>>,
) -> ([u8; 32], Vec<[u8; 32]>) {
    let current = fingerprint(&parts(context.map(|c| context_text(c, 0))));
    let legacy = context.map_or_else(Vec::new, |c| {
        let zeros = c.values().iter().filter(|v| **v == 0.0).count() as u32;
        (1..(1u32 << zeros))
            .map(|minus| fingerprint(&parts(Some(context_text(c, minus)))))
            .collect()
    });
    (current, legacy)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_signing_of_the_zeros_is_a_legacy_fingerprint() {
        let c = Context::new([0.0, 30.0, 0.0]).unwrap();
        let parts = |c: Option<String>| vec![c];
        let (current, legacy) = fingerprints(Some(&c), parts);
        assert_eq!(legacy.len(), 3);
        let texts = ["0,30,-0", "-0,30,0", "-0,30,-0"].map(|t| {
            let bits: Vec<String> = t
                .split(',')
                .map(|v| v.parse::<f64>().unwrap().to_bits().to_string())
                .collect();
            fingerprint(&[Some(bits.join(","))])
        });
        for t in texts {
            assert!(legacy.contains(&t));
        }
        assert!(!legacy.contains(&current));
        let none = Context::new([1.0, 30.0, 2.0]).unwrap();
        assert!(fingerprints(Some(&none), parts).1.is_empty());
    }
}

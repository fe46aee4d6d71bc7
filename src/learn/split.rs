//! The validation split: a deterministic fraction of a user's feedback, chosen by a stable hash
//! of each event's identity, so an event stays on its side as more feedback arrives.

use sha2::{Digest, Sha256};

use super::Feedback;

/// Whether the event with this identity belongs to the validation set.
///
/// The first 8 bytes of SHA-256(identity), read as a fraction of 2⁶⁴, are compared with
/// `fraction`: stable across builds, platforms and releases, unlike `std`'s hashers.
pub fn is_validation(identity: &[u8], fraction: f64) -> bool {
    position(identity) < fraction
}

/// Where an identity falls in [0, 1): the first 8 bytes of its SHA-256 as a fraction of 2⁶⁴.
pub fn position(identity: &[u8]) -> f64 {
    let digest = Sha256::digest(identity);
    let mut head = [0u8; 8];
    head.copy_from_slice(&digest[..8]);
    u64::from_be_bytes(head) as f64 / 18_446_744_073_709_551_616.0
}

/// Splits identified feedback into (training, validation) by [`is_validation`] on each
/// event's id, keeping the stored order on each side: the one split every trainer uses.
pub fn split_feedback(
    events: &[(String, Feedback)],
    fraction: f64,
) -> (Vec<Feedback>, Vec<Feedback>) {
    let mut training = Vec::with_capacity(events.len());
    let mut validation = Vec::new();
    for (id, f) in events {
        if is_validation(id.as_bytes(), fraction) {
            validation.push(*f);
        } else {
            training.push(*f);
        }
    }
    (training, validation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::action::{Action, Reward};
    use crate::domain::context::Context;

    fn held_out(ids: &[String]) -> Vec<&String> {
        ids.iter()
            .filter(|id| is_validation(id.as_bytes(), 0.2))
            .collect()
    }

    #[test]
    fn takes_about_the_requested_fraction() {
        let ids: Vec<String> = (0..10_000).map(|i| format!("event-{i}")).collect();
        let share = held_out(&ids).len() as f64 / ids.len() as f64;
        assert!((share - 0.2).abs() < 0.02, "share {share}");
    }

    #[test]
    fn an_event_keeps_its_side_as_more_events_arrive() {
        let few: Vec<String> = (0..50).map(|i| format!("e{i}")).collect();
        let many: Vec<String> = (0..500).map(|i| format!("e{i}")).collect();
        let (v_few, v_many) = (held_out(&few), held_out(&many));
        assert!(!v_few.is_empty());
        assert!(v_few.iter().all(|e| v_many.contains(e)));
        assert_eq!(
            v_many.iter().filter(|e| few.contains(e)).count(),
            v_few.len()
        );
    }

    #[test]
    fn split_feedback_partitions_by_id_in_stored_order() {
        let events: Vec<(String, Feedback)> = (0..200)
            .map(|i| {
                let context = Context::new([f64::from(i), 20.0, 90.0]).unwrap();
                (
                    format!("e{i}"),
                    Feedback {
                        context,
                        action: Action::LaneKeep,
                        reward: Reward::Agree,
                        propensity: None,
                    },
                )
            })
            .collect();
        let (training, validation) = split_feedback(&events, 0.2);
        let expected: Vec<Feedback> = events
            .iter()
            .filter(|(id, _)| is_validation(id.as_bytes(), 0.2))
            .map(|(_, f)| *f)
            .collect();
        assert_eq!(validation, expected);
        assert_eq!(training.len() + validation.len(), events.len());
        assert!(
            training
                .windows(2)
                .all(|w| w[0].context.values()[0] < w[1].context.values()[0])
        );
    }

    #[test]
    fn zero_and_one_are_the_extremes() {
        assert!(!is_validation(b"x", 0.0));
        assert!(is_validation(b"x", 1.0));
    }
}

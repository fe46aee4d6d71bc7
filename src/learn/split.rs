//! The validation split: a deterministic fraction of a user's feedback, chosen by a stable hash
//! of each event's identity, so an event stays on its side as more feedback arrives.

use sha2::{Digest, Sha256};

/// Whether the event with this identity belongs to the validation set.
///
/// The first 8 bytes of SHA-256(identity), read as a fraction of 2⁶⁴, are compared with
/// `fraction`: stable across builds, platforms and releases, unlike `std`'s hashers.
pub fn is_validation(identity: &[u8], fraction: f64) -> bool {
    let digest = Sha256::digest(identity);
    let mut head = [0u8; 8];
    head.copy_from_slice(&digest[..8]);
    let position = u64::from_be_bytes(head) as f64 / 18_446_744_073_709_551_616.0;
    position < fraction
}

/// Splits `items` into (training, validation) by [`is_validation`] on each item's identity,
/// keeping the input order on each side.
pub fn split<T: Clone>(
    items: &[T],
    fraction: f64,
    identity: impl Fn(&T) -> Vec<u8>,
) -> (Vec<T>, Vec<T>) {
    let mut training = Vec::with_capacity(items.len());
    let mut validation = Vec::new();
    for item in items {
        if is_validation(&identity(item), fraction) {
            validation.push(item.clone());
        } else {
            training.push(item.clone());
        }
    }
    (training, validation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn takes_about_the_requested_fraction() {
        let ids: Vec<String> = (0..10_000).map(|i| format!("event-{i}")).collect();
        let (_, validation) = split(&ids, 0.2, |s| s.as_bytes().to_vec());
        let share = validation.len() as f64 / ids.len() as f64;
        assert!((share - 0.2).abs() < 0.02, "share {share}");
    }

    #[test]
    fn an_event_keeps_its_side_as_more_events_arrive() {
        let few: Vec<String> = (0..50).map(|i| format!("e{i}")).collect();
        let many: Vec<String> = (0..500).map(|i| format!("e{i}")).collect();
        let (_, v_few) = split(&few, 0.2, |s| s.as_bytes().to_vec());
        let (_, v_many) = split(&many, 0.2, |s| s.as_bytes().to_vec());
        assert!(!v_few.is_empty());
        assert!(v_few.iter().all(|e| v_many.contains(e)));
        assert_eq!(
            v_many.iter().filter(|e| few.contains(e)).count(),
            v_few.len()
        );
    }

    #[test]
    fn zero_and_one_are_the_extremes() {
        assert!(!is_validation(b"x", 0.0));
        assert!(is_validation(b"x", 1.0));
    }
}

//! Self-contained decision ids: what was decided, for whom, and when, authenticated with a
//! server secret, so issuing a decision writes nothing and a restart keeps ids valid.
//!
//! Layout before base64url: format (1) · issued ms (8) · nonce (8) · context (3 × 8) ·
//! flags (1: action, explored, policy source) · model version (8, −1 for none) · HMAC-SHA256
//! over all of it and the user id, truncated to 16 bytes. 66 bytes encode to 88 characters of
//! the event-id alphabet, so a decision id can be used as an event id.

use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use crate::domain::action::Action;
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;

const FORMAT: u8 = 1;
const PAYLOAD: usize = 1 + 8 + 8 + 24 + 1 + 8;
const TAG: usize = 16;

/// The longest decision id a request may carry: the event-id limit, since a decision id is
/// also the default event id. Today's ids are 88 characters.
pub const MAX_TEXT_LEN: usize = 128;

/// Whether `text` can be a decision id at all: 1 to [`MAX_TEXT_LEN`] characters of the
/// base64url alphabet. Only [`DecisionKey::verify`] says whether it is one.
pub fn check_text(text: &str) -> Result<(), String> {
    let len = text.chars().count();
    if !(1..=MAX_TEXT_LEN).contains(&len) {
        return Err(format!(
            "decision_id must be 1 to {MAX_TEXT_LEN} characters long, got {len}"
        ));
    }
    if let Some(bad) = text
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_')))
    {
        return Err(format!(
            "decision_id may only contain A-Z a-z 0-9 - _, got {bad:?}"
        ));
    }
    Ok(())
}

/// What a decision id carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionClaims {
    /// When the decision was issued, ms since the epoch.
    pub issued_ms: i64,
    /// Random per decision; also the seed of an exploring decision's arm.
    pub nonce: u64,
    /// The context decided on.
    pub context: Context,
    /// The arm chosen.
    pub action: Action,
    /// Whether the arm was chosen uniformly at random.
    pub explored: bool,
    /// Which policy decided.
    pub source: PolicySource,
    /// Its version.
    pub model_version: Option<i64>,
}

impl DecisionClaims {
    /// Probability with which the arm was chosen.
    pub fn propensity(&self) -> f64 {
        if self.explored { 0.5 } else { 1.0 }
    }
}

/// Why a decision id was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecisionIdError {
    /// Not a decision id at all.
    #[error("decision_id is not a decision id issued by this service")]
    Malformed,
    /// Forged, altered, or issued to another user.
    #[error("decision_id was not issued to this user")]
    Foreign,
    /// Older than the configured lifetime.
    #[error("decision_id has expired")]
    Expired,
}

/// Issues and checks decision ids with the server secret.
#[derive(Clone)]
pub struct DecisionKey {
    mac: Hmac<Sha256>,
}

impl DecisionKey {
    /// A key from the stored secret.
    pub fn new(secret: &[u8]) -> Result<Self, String> {
        let mac = <Hmac<Sha256> as KeyInit>::new_from_slice(secret)
            .map_err(|e| format!("decision secret unusable: {e}"))?;
        Ok(Self { mac })
    }

    fn tag(&self, payload: &[u8], user: &UserId) -> [u8; TAG] {
        let mut mac = self.mac.clone();
        mac.update(payload);
        mac.update(user.as_str().as_bytes());
        let full = mac.finalize().into_bytes();
        let mut tag = [0u8; TAG];
        tag.copy_from_slice(&full[..TAG]);
        tag
    }

    /// The decision id of `claims` for `user`.
    pub fn issue(&self, user: &UserId, c: &DecisionClaims) -> String {
        let source = match c.source {
            PolicySource::Personal => 0,
            PolicySource::Population => 1,
            PolicySource::Default => 2,
        };
        let flags = (c.action.index() as u8) | (u8::from(c.explored) << 1) | (source << 2);
        let [front, rear, speed] = c.context.values().map(f64::to_be_bytes);
        // On the stack: one allocation a decision fewer, for the id's text only.
        let mut bytes = [0u8; PAYLOAD + TAG];
        let fields: [&[u8]; 8] = [
            &[FORMAT],
            &c.issued_ms.to_be_bytes(),
            &c.nonce.to_be_bytes(),
            &front,
            &rear,
            &speed,
            &[flags],
            &c.model_version.unwrap_or(-1).to_be_bytes(),
        ];
        let mut at = 0;
        for field in fields {
            bytes[at..at + field.len()].copy_from_slice(field);
            at += field.len();
        }
        debug_assert_eq!(at, PAYLOAD, "the fields fill the payload");
        let tag = self.tag(&bytes[..PAYLOAD], user);
        bytes[PAYLOAD..].copy_from_slice(&tag);
        URL_SAFE_NO_PAD.encode(bytes)
    }

    /// Checks a decision id for `user`; `ttl_ms` is its lifetime.
    pub fn verify(
        &self,
        user: &UserId,
        id: &str,
        now_ms: i64,
        ttl_ms: i64,
    ) -> Result<DecisionClaims, DecisionIdError> {
        let bytes = URL_SAFE_NO_PAD
            .decode(id)
            .map_err(|_| DecisionIdError::Malformed)?;
        if bytes.len() != PAYLOAD + TAG || bytes[0] != FORMAT {
            return Err(DecisionIdError::Malformed);
        }
        let (payload, tag) = bytes.split_at(PAYLOAD);
        let mut mac = self.mac.clone();
        mac.update(payload);
        mac.update(user.as_str().as_bytes());
        mac.verify_truncated_left(tag)
            .map_err(|_| DecisionIdError::Foreign)?;

        let word = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&payload[at..at + 8]);
            b
        };
        let issued_ms = i64::from_be_bytes(word(1));
        let nonce = u64::from_be_bytes(word(9));
        let values = [17, 25, 33].map(|at| f64::from_be_bytes(word(at)));
        let context = Context::new(values).map_err(|_| DecisionIdError::Malformed)?;
        let flags = payload[41];
        let action = if flags & 1 == 0 {
            Action::LaneChange
        } else {
            Action::LaneKeep
        };
        let source = match (flags >> 2) & 3 {
            0 => PolicySource::Personal,
            1 => PolicySource::Population,
            2 => PolicySource::Default,
            _ => return Err(DecisionIdError::Malformed),
        };
        let version = i64::from_be_bytes(word(42));
        if now_ms.saturating_sub(issued_ms) >= ttl_ms || issued_ms > now_ms.saturating_add(60_000) {
            return Err(DecisionIdError::Expired);
        }
        Ok(DecisionClaims {
            issued_ms,
            nonce,
            context,
            action,
            explored: flags & 2 != 0,
            source,
            model_version: (version >= 0).then_some(version),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn claims() -> DecisionClaims {
        DecisionClaims {
            issued_ms: 1_000_000,
            nonce: 42,
            context: Context::new([55.0, 20.5, 90.0]).unwrap(),
            action: Action::LaneChange,
            explored: true,
            source: PolicySource::Population,
            model_version: Some(7),
        }
    }

    #[test]
    fn round_trips_within_its_lifetime_and_fits_the_event_id_alphabet() {
        let key = DecisionKey::new(b"secret").unwrap();
        let user = UserId::parse("u1").unwrap();
        let id = key.issue(&user, &claims());
        assert!(crate::domain::ids::EventId::parse(&id).is_ok(), "{id}");
        assert_eq!(key.verify(&user, &id, 1_000_500, 10_000), Ok(claims()));
        assert_eq!(
            key.verify(&user, &id, 1_010_000, 10_000),
            Err(DecisionIdError::Expired)
        );
    }

    #[test]
    fn refuses_other_users_other_keys_and_altered_ids() {
        let key = DecisionKey::new(b"secret").unwrap();
        let user = UserId::parse("u1").unwrap();
        let id = key.issue(&user, &claims());
        let other = UserId::parse("u2").unwrap();
        assert_eq!(
            key.verify(&other, &id, 1_000_000, 10_000),
            Err(DecisionIdError::Foreign)
        );
        let wrong_key = DecisionKey::new(b"other").unwrap();
        assert_eq!(
            wrong_key.verify(&user, &id, 1_000_000, 10_000),
            Err(DecisionIdError::Foreign)
        );
        let mut altered = id.clone().into_bytes();
        altered[20] = if altered[20] == b'A' { b'B' } else { b'A' };
        let altered = String::from_utf8(altered).unwrap();
        assert!(key.verify(&user, &altered, 1_000_000, 10_000).is_err());
        assert_eq!(
            key.verify(&user, "nope", 0, 10),
            Err(DecisionIdError::Malformed)
        );
    }
}

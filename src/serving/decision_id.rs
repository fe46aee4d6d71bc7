//! Self-contained decision ids: what was decided, for whom, when and how, authenticated
//! with a server secret, so issuing a decision writes nothing and a restart keeps ids valid.
//!
//! Layout before base64url (format 2): format (1) · issued ms (8) · nonce (8) · context
//! (3 × 8) · flags (2: action, explored, policy source, strategy, constraint) · propensity (8)
//! · model version (8, −1 for none) · HMAC-SHA256 over all of it and the user id, truncated
//! to 16 bytes. 75 bytes encode to 100 characters of the event-id alphabet, so a decision id
//! can be used as an event id. Format 1 ids (66 bytes, one flags byte, no strategy or
//! propensity: 0.5 when explored, else 1) stay redeemable.

use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use crate::domain::action::Action;
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;
use crate::serving::envelope::Constraint;
use crate::serving::exploration::Strategy;

const FORMAT: u8 = 2;
const PAYLOAD: usize = 1 + 8 + 8 + 24 + 2 + 8 + 8;
/// Format 1: one flags byte, no propensity.
const FORMAT_1: u8 = 1;
const PAYLOAD_1: usize = 1 + 8 + 8 + 24 + 1 + 8;
const TAG: usize = 16;

/// The longest decision id a request may carry: the event-id limit, since a decision id is
/// also the default event id. Today's ids are 100 characters.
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
    /// Whether the arm came from the strategy's random draw.
    pub explored: bool,
    /// The probability with which the arm was chosen.
    pub propensity: f64,
    /// The strategy that chose it.
    pub strategy: Strategy,
    /// The safety limit that forced `lane_keep`, if one did.
    pub constraint: Option<Constraint>,
    /// Which policy decided.
    pub source: PolicySource,
    /// Its version.
    pub model_version: Option<i64>,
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
        let constraint: u16 = match c.constraint {
            None => 0,
            Some(Constraint::MinRearGapM) => 1,
            Some(Constraint::MinRearTimeGapS) => 2,
        };
        let flags = (c.action.index() as u16)
            | (u16::from(c.explored) << 1)
            | (source << 2)
            | (u16::from(c.strategy.code()) << 4)
            | (constraint << 7);
        let [front, rear, speed] = c.context.values().map(f64::to_be_bytes);
        // On the stack: one allocation a decision fewer, for the id's text only.
        let mut bytes = [0u8; PAYLOAD + TAG];
        let fields: [&[u8]; 9] = [
            &[FORMAT],
            &c.issued_ms.to_be_bytes(),
            &c.nonce.to_be_bytes(),
            &front,
            &rear,
            &speed,
            &flags.to_be_bytes(),
            &c.propensity.to_be_bytes(),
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
        let claims = self.read(user, id)?;
        let issued_ms = claims.issued_ms;
        if now_ms.saturating_sub(issued_ms) >= ttl_ms || issued_ms > now_ms.saturating_add(60_000) {
            return Err(DecisionIdError::Expired);
        }
        Ok(claims)
    }

    /// What a decision id for `user` carries, checked to be this key's but not for its
    /// lifetime: for showing how a stored event's decision was made.
    pub fn read(&self, user: &UserId, id: &str) -> Result<DecisionClaims, DecisionIdError> {
        let bytes = URL_SAFE_NO_PAD
            .decode(id)
            .map_err(|_| DecisionIdError::Malformed)?;
        let payload_len = match bytes.first() {
            Some(&FORMAT) => PAYLOAD,
            Some(&FORMAT_1) => PAYLOAD_1,
            _ => return Err(DecisionIdError::Malformed),
        };
        if bytes.len() != payload_len + TAG {
            return Err(DecisionIdError::Malformed);
        }
        let (payload, tag) = bytes.split_at(payload_len);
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
        let (flags, propensity, version_at) = if payload_len == PAYLOAD {
            let flags = u16::from_be_bytes([payload[41], payload[42]]);
            (flags, Some(f64::from_be_bytes(word(43))), 51)
        } else {
            (u16::from(payload[41]), None, 42)
        };
        let action = if flags & 1 == 0 {
            Action::LaneChange
        } else {
            Action::LaneKeep
        };
        let explored = flags & 2 != 0;
        let source = match (flags >> 2) & 3 {
            0 => PolicySource::Personal,
            1 => PolicySource::Population,
            2 => PolicySource::Default,
            _ => return Err(DecisionIdError::Malformed),
        };
        let (strategy, propensity, constraint) = match propensity {
            // Format 1 knew only the coin and the greedy arm.
            None if explored => (Strategy::Uniform, 0.5, None),
            None => (Strategy::Greedy, 1.0, None),
            Some(p) => {
                let strategy = Strategy::from_code(((flags >> 4) & 7) as u8)
                    .ok_or(DecisionIdError::Malformed)?;
                let constraint = match (flags >> 7) & 3 {
                    0 => None,
                    1 => Some(Constraint::MinRearGapM),
                    2 => Some(Constraint::MinRearTimeGapS),
                    _ => return Err(DecisionIdError::Malformed),
                };
                if !(p > 0.0 && p <= 1.0) {
                    return Err(DecisionIdError::Malformed);
                }
                (strategy, p, constraint)
            }
        };
        let version = i64::from_be_bytes(word(version_at));
        Ok(DecisionClaims {
            issued_ms,
            nonce,
            context,
            action,
            explored,
            propensity,
            strategy,
            constraint,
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
            propensity: 0.05,
            strategy: Strategy::Epsilon,
            constraint: None,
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
    fn a_constrained_decision_round_trips_and_ids_stay_within_the_event_id_limit() {
        let key = DecisionKey::new(b"secret").unwrap();
        let user = UserId::parse("u1").unwrap();
        let constrained = DecisionClaims {
            action: Action::LaneKeep,
            explored: false,
            propensity: 1.0,
            constraint: Some(Constraint::MinRearTimeGapS),
            source: PolicySource::Default,
            model_version: None,
            ..claims()
        };
        let id = key.issue(&user, &constrained);
        assert_eq!(id.len(), 100);
        assert!(id.len() <= MAX_TEXT_LEN);
        assert_eq!(key.verify(&user, &id, 1_000_000, 10_000), Ok(constrained));
    }

    #[test]
    fn format_1_ids_stay_redeemable_as_the_coin_or_the_greedy_arm() {
        let key = DecisionKey::new(b"secret").unwrap();
        let user = UserId::parse("u1").unwrap();
        // A format 1 id as the previous layout wrote it: one flags byte (lane_keep, explored,
        // population) and no propensity.
        let mut payload = vec![FORMAT_1];
        payload.extend_from_slice(&1_000_000i64.to_be_bytes());
        payload.extend_from_slice(&42u64.to_be_bytes());
        for v in [55.0f64, 20.5, 90.0] {
            payload.extend_from_slice(&v.to_be_bytes());
        }
        payload.push(1 | 2 | (1 << 2));
        payload.extend_from_slice(&7i64.to_be_bytes());
        assert_eq!(payload.len(), PAYLOAD_1);
        let tag = key.tag(&payload, &user);
        payload.extend_from_slice(&tag);
        let id = URL_SAFE_NO_PAD.encode(&payload);
        assert_eq!(id.len(), 88);
        let claims = key.verify(&user, &id, 1_000_000, 10_000).unwrap();
        assert_eq!(claims.action, Action::LaneKeep);
        assert_eq!(
            (claims.strategy, claims.propensity, claims.explored),
            (Strategy::Uniform, 0.5, true)
        );
        assert_eq!(claims.source, PolicySource::Population);
        assert_eq!(claims.model_version, Some(7));
        assert_eq!(claims.constraint, None);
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

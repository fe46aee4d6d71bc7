//! Token secrets: `tct_<12 hex id>_<43 base64url chars>` (256 random bits). Only the SHA-256
//! of the secret part is stored; a presented secret is compared with it in constant time.

use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

const PREFIX: &str = "tct_";
const ID_LEN: usize = 12;

/// A token as issued: its id and the whole secret string (shown once).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IssuedToken {
    /// The public id (for listing and revoking).
    pub id: String,
    /// The bearer secret.
    pub secret: String,
    /// SHA-256 of the secret part, the only thing stored.
    pub hash: [u8; 32],
}

/// SHA-256 of a secret.
pub fn hash(secret: &str) -> [u8; 32] {
    Sha256::digest(secret.as_bytes()).into()
}

/// A new random token.
pub fn generate() -> Result<IssuedToken, String> {
    let mut bytes = [0u8; 6 + 32];
    getrandom::fill(&mut bytes).map_err(|e| format!("no randomness for a token: {e}"))?;
    let id: String = bytes[..6].iter().map(|b| format!("{b:02x}")).collect();
    let secret_part = URL_SAFE_NO_PAD.encode(&bytes[6..]);
    Ok(IssuedToken {
        secret: format!("{PREFIX}{id}_{secret_part}"),
        hash: hash(&secret_part),
        id,
    })
}

/// Splits a presented token into its id and secret part; `None` when it has another shape.
pub fn split(presented: &str) -> Option<(&str, &str)> {
    let rest = presented.strip_prefix(PREFIX)?;
    let (id, secret) = (rest.get(..ID_LEN)?, rest.get(ID_LEN..)?.strip_prefix('_')?);
    (id.bytes().all(|b| b.is_ascii_hexdigit()) && !secret.is_empty()).then_some((id, secret))
}

/// Whether `secret` hashes to `stored`, in time independent of where they differ.
pub fn matches(secret: &str, stored: &[u8]) -> bool {
    hash(secret).ct_eq(stored).into()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_generated_token_splits_and_matches_only_its_own_hash() {
        let t = generate().unwrap();
        let (id, secret) = split(&t.secret).unwrap();
        assert_eq!(id, t.id);
        assert!(matches(secret, &t.hash));
        assert!(!matches("other", &t.hash));
        assert_ne!(generate().unwrap().secret, t.secret);
        assert!(t.secret.len() > 50);
    }

    #[test]
    fn other_shapes_do_not_split() {
        for bad in [
            "",
            "tct_",
            "tct_0123456789ab",
            "tct_0123456789ab_",
            "tct_zzzzzzzzzzzz_x",
            "bearer",
        ] {
            assert_eq!(split(bad), None, "{bad}");
        }
    }
}

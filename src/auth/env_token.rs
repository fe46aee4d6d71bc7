//! The environment admin token (`TACTICIAN_ADMIN_TOKEN`): an admin token for containers,
//! in force exactly while the variable is set. Its hash is stored under [`ENV_ADMIN_ID`] at
//! start; a start without the variable revokes it; a value revoked over the API stays
//! revoked until the variable's value changes. Every process of a deployment gets the same
//! variable, or the processes disagree about it.

use super::registry::ENV_ADMIN_ID;
use super::token::hash;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::store::tokens::NewToken;
use crate::store::{Store, StoreError};

/// The fewest characters of an environment admin token.
pub const MIN_CHARS: usize = 16;

/// Whether `secret` can authenticate at all: a bearer credential is one run of visible
/// ASCII characters (a header value is ASCII, and the scheme is split off at a space).
pub fn check(secret: &str) -> Result<(), String> {
    if secret.len() < MIN_CHARS {
        return Err(format!(
            "TACTICIAN_ADMIN_TOKEN must be at least {MIN_CHARS} characters, got {}",
            secret.chars().count()
        ));
    }
    if let Some(bad) = secret.chars().find(|c| !c.is_ascii_graphic()) {
        return Err(format!(
            "TACTICIAN_ADMIN_TOKEN may hold only visible ASCII characters (no spaces), got {bad:?}"
        ));
    }
    Ok(())
}

/// Brings the stored environment token in line with the variable (`None`: unset).
pub async fn reconcile(store: &dyn Store, secret: Option<&str>) -> Result<(), StoreError> {
    let stored = store
        .list_tokens()
        .await?
        .into_iter()
        .find(|t| t.id == ENV_ADMIN_ID);
    match (secret, stored) {
        (Some(secret), Some(t)) if t.secret_hash == hash(secret) => {
            if t.revoked_at.is_some() {
                tracing::warn!(
                    "TACTICIAN_ADMIN_TOKEN stays revoked: this value was revoked over the API; set another value to use the variable again"
                );
            }
        }
        (Some(secret), _) => {
            store
                .create_token(NewToken {
                    id: ENV_ADMIN_ID.to_string(),
                    name: "TACTICIAN_ADMIN_TOKEN".to_string(),
                    role: Role::Admin,
                    user_id: None,
                    secret_hash: hash(secret),
                    created_at: Timestamp::now(),
                })
                .await?;
            tracing::info!("TACTICIAN_ADMIN_TOKEN is in force");
        }
        (None, Some(t)) if t.revoked_at.is_none() => {
            store.revoke_token(ENV_ADMIN_ID).await?;
            tracing::warn!(
                "TACTICIAN_ADMIN_TOKEN is not set: the environment admin token set before is revoked"
            );
        }
        (None, _) => {}
    }
    Ok(())
}

//! The tokens in memory. A background task re-reads them whenever the stored token version
//! changes, so a revocation made by any process (the API or the CLI) takes effect within
//! [`REFRESH_INTERVAL`].

use std::collections::HashMap;
use std::sync::RwLock;
use std::time::Duration;

use compact_str::CompactString;

use super::token::{matches, split};
use super::{Principal, Role};
use crate::domain::ids::UserId;
use crate::store::tokens::TokenRecord;
use crate::store::{Store, StoreError};

/// How often the stored token version is checked.
pub const REFRESH_INTERVAL: Duration = Duration::from_millis(250);

/// The id under which `TACTICIAN_ADMIN_TOKEN`'s hash is stored.
pub const ENV_ADMIN_ID: &str = "env-admin";

/// Why a request was not authenticated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    /// No `Authorization` header.
    #[error("this operation needs a bearer token (Authorization: Bearer <token>)")]
    Missing,
    /// Not `Bearer <token>`.
    #[error("the Authorization header must be \"Bearer <token>\"")]
    Malformed,
    /// Unknown or revoked.
    #[error("the bearer token is not valid")]
    Invalid,
}

/// An active token as requests need it.
struct Active {
    /// Copied into every [`Principal`] it authenticates (inline: no count to share).
    id: CompactString,
    record: TokenRecord,
}

#[derive(Default)]
struct Snapshot {
    version: i64,
    active: HashMap<String, Active>,
    /// Whether the database has ever held a token (revoked ones count: tokens are never
    /// deleted), so that authentication, once on, stays on whatever is revoked.
    ever_held: bool,
}

impl Snapshot {
    fn open(&self, anonymous_when_empty: bool) -> bool {
        anonymous_when_empty && !self.ever_held
    }
}

/// Active tokens, and whether anonymous access is allowed: only until the database holds
/// its first token.
pub struct TokenRegistry {
    snapshot: RwLock<Snapshot>,
    anonymous_when_empty: bool,
}

impl TokenRegistry {
    /// An empty registry; `anonymous_when_empty` is true on loopback or with
    /// `--allow-anonymous`.
    pub fn new(anonymous_when_empty: bool) -> Self {
        Self {
            snapshot: RwLock::new(Snapshot {
                version: -1,
                active: HashMap::new(),
                ever_held: false,
            }),
            anonymous_when_empty,
        }
    }

    /// Whether requests without a token are served: it is allowed, and the database has
    /// never held a token.
    pub fn is_open(&self) -> bool {
        self.snapshot
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .open(self.anonymous_when_empty)
    }

    /// Who presents this `Authorization` header.
    pub fn authenticate(&self, header: Option<&str>) -> Result<Principal, AuthError> {
        let snapshot = self.snapshot.read().unwrap_or_else(|p| p.into_inner());
        let Some(header) = header else {
            return if snapshot.open(self.anonymous_when_empty) {
                Ok(Principal::Anonymous)
            } else {
                Err(AuthError::Missing)
            };
        };
        let (scheme, presented) = header.trim().split_once(' ').ok_or(AuthError::Malformed)?;
        let presented = presented.trim();
        if !scheme.eq_ignore_ascii_case("bearer") || presented.is_empty() {
            return Err(AuthError::Malformed);
        }
        let found = match split(presented) {
            Some((id, secret)) => snapshot
                .active
                .get(id)
                .filter(|t| matches(secret, &t.record.secret_hash)),
            None => None,
        };
        let found = found.or_else(|| {
            snapshot
                .active
                .get(ENV_ADMIN_ID)
                .filter(|t| matches(presented, &t.record.secret_hash))
        });
        let token = found.ok_or(AuthError::Invalid)?;
        Ok(Principal::Token {
            id: token.id.clone(),
            role: token.record.role,
            user: token.record.user_id.clone(),
        })
    }

    /// The role of the active token `id`; `None` once it is revoked (or never was).
    pub fn active_role(&self, id: &str) -> Option<Role> {
        self.snapshot
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .active
            .get(id)
            .map(|t| t.record.role)
    }

    /// Re-reads the tokens if their stored version changed.
    pub async fn refresh(&self, store: &dyn Store) -> Result<(), StoreError> {
        let version = store.tokens_version().await?;
        if version
            == self
                .snapshot
                .read()
                .unwrap_or_else(|p| p.into_inner())
                .version
        {
            return Ok(());
        }
        let tokens = store.list_tokens().await?;
        let held_now = !tokens.is_empty();
        let active: HashMap<String, Active> = tokens
            .into_iter()
            .filter(|t| t.revoked_at.is_none())
            .map(|t| {
                let id = CompactString::new(&t.id);
                (t.id.clone(), Active { id, record: t })
            })
            .collect();
        let mut snapshot = self.snapshot.write().unwrap_or_else(|p| p.into_inner());
        // Two refreshes can overlap (the background one and a handler's): the older read
        // must not replace the newer one, or a just-revoked token would pass again.
        if version < snapshot.version {
            return Ok(());
        }
        let fresh = Snapshot {
            version,
            active,
            ever_held: held_now || snapshot.ever_held,
        };
        let (was, is) = (
            snapshot.open(self.anonymous_when_empty),
            fresh.open(self.anonymous_when_empty),
        );
        // The first refresh (version -1) is the start, which `app` reports itself.
        if snapshot.version >= 0 && was && !is {
            tracing::warn!(
                "authentication switched on: the first API token was created; requests without a token are refused from now on"
            );
        }
        *snapshot = fresh;
        Ok(())
    }
}

/// Convenience for tests and the CLI: an `hmi` token must name its user, others must not.
pub fn check_binding(role: Role, user: Option<&UserId>) -> Result<(), String> {
    match (role, user) {
        (Role::Hmi, None) => {
            Err("an hmi token must be bound to a user (--user / \"user_id\")".into())
        }
        (Role::Hmi, Some(_)) => Ok(()),
        (_, Some(_)) => Err(format!(
            "only hmi tokens are bound to a user, not {}",
            role.as_str()
        )),
        (_, None) => Ok(()),
    }
}

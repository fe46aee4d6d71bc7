//! API tokens: only a secret's hash is kept; every change moves a version counter, so other
//! processes notice and re-read.

use async_trait::async_trait;
use serde::Serialize;

use super::StoreError;
use crate::domain::ids::UserId;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;

/// Keeping API tokens.
#[async_trait]
pub trait Tokens: Send + Sync {
    /// Stores an API token (replacing one with the same id).
    async fn create_token(&self, token: NewToken) -> Result<TokenRecord, StoreError>;
    /// Revokes a token; `false` when no active token has this id.
    async fn revoke_token(&self, id: &str) -> Result<bool, StoreError>;
    /// Every token, revoked ones included.
    async fn list_tokens(&self) -> Result<Vec<TokenRecord>, StoreError>;
    /// Changes with every token change, whichever process made it.
    async fn tokens_version(&self) -> Result<i64, StoreError>;
}

/// A stored API token (without its secret).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TokenRecord {
    /// Public id.
    pub id: String,
    /// A label for people.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// The user an `hmi` token is bound to.
    pub user_id: Option<UserId>,
    /// SHA-256 of the secret.
    #[serde(skip)]
    pub secret_hash: Vec<u8>,
    /// When it was created.
    pub created_at: Timestamp,
    /// When it was revoked.
    pub revoked_at: Option<Timestamp>,
}

/// A token to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewToken {
    /// Public id.
    pub id: String,
    /// A label for people.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// The bound user.
    pub user_id: Option<UserId>,
    /// SHA-256 of the secret.
    pub secret_hash: [u8; 32],
    /// When.
    pub created_at: Timestamp,
}

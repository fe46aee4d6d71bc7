//! API tokens in PostgreSQL: the `api_tokens` table and the `tokens_version` counter in
//! `meta`. The functions take a connection so that the server's writes and the
//! `tactician token` commands (another process) share them; each change and its version
//! bump belong in one transaction, so call them inside one.

use async_trait::async_trait;
use sqlx::PgConnection;

use super::{Applied, PostgresStore, WriteJob};
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::store::error::During;
use crate::store::rows;
use crate::store::tokens::{NewToken, TokenRecord};
use crate::store::{StoreError, Tokens};

/// Moves the version counter, so that every process re-reads the tokens. The UPDATE locks
/// the counter's row until the transaction ends, so concurrent token changes commit one
/// after the other and each moves it.
async fn bump_version(conn: &mut PgConnection) -> Result<(), sqlx::Error> {
    sqlx::query("UPDATE meta SET value = value + 1 WHERE key = 'tokens_version'")
        .execute(conn)
        .await?;
    Ok(())
}

/// Stores a token (replacing one with the same id: how `TACTICIAN_ADMIN_TOKEN` is kept current).
pub async fn create(conn: &mut PgConnection, t: &NewToken) -> Result<TokenRecord, StoreError> {
    sqlx::query(
        "INSERT INTO api_tokens (id, name, role, user_id, secret_hash, created_at)
         VALUES ($1, $2, $3, $4, $5, $6)
         ON CONFLICT (id) DO UPDATE SET name = excluded.name, role = excluded.role,
             user_id = excluded.user_id, secret_hash = excluded.secret_hash,
             created_at = excluded.created_at, revoked_at = NULL",
    )
    .bind(&t.id)
    .bind(&t.name)
    .bind(t.role.as_str())
    .bind(t.user_id.as_ref().map(UserId::as_str))
    .bind(&t.secret_hash[..])
    .bind(t.created_at.to_rfc3339())
    .execute(&mut *conn)
    .await?;
    bump_version(conn).await?;
    Ok(TokenRecord {
        id: t.id.clone(),
        name: t.name.clone(),
        role: t.role,
        user_id: t.user_id.clone(),
        secret_hash: t.secret_hash.to_vec(),
        created_at: t.created_at,
        revoked_at: None,
    })
}

/// Revokes a token; `false` when no active token has this id.
pub async fn revoke(
    conn: &mut PgConnection,
    id: &str,
    now: &Timestamp,
) -> Result<bool, StoreError> {
    let n =
        sqlx::query("UPDATE api_tokens SET revoked_at = $1 WHERE id = $2 AND revoked_at IS NULL")
            .bind(now.to_rfc3339())
            .bind(id)
            .execute(&mut *conn)
            .await?
            .rows_affected();
    if n > 0 {
        bump_version(conn).await?;
    }
    Ok(n > 0)
}

/// Revokes every `hmi` token bound to `user` (on erasure).
pub async fn revoke_for_user(
    conn: &mut PgConnection,
    user: &UserId,
    now: &Timestamp,
) -> Result<(), StoreError> {
    let n = sqlx::query(
        "UPDATE api_tokens SET revoked_at = $1 WHERE user_id = $2 AND revoked_at IS NULL",
    )
    .bind(now.to_rfc3339())
    .bind(user.as_str())
    .execute(&mut *conn)
    .await?
    .rows_affected();
    if n > 0 {
        bump_version(conn).await?;
    }
    Ok(())
}

/// Every token, oldest first.
pub async fn list(conn: &mut PgConnection) -> Result<Vec<TokenRecord>, StoreError> {
    let rows = sqlx::query(
        "SELECT id, name, role, user_id, secret_hash, created_at, revoked_at FROM api_tokens
         ORDER BY created_at, id",
    )
    .fetch_all(&mut *conn)
    .await?;
    rows.iter().map(rows::token_record).collect()
}

/// The token version counter (0 before the migration that keeps it).
pub async fn version(conn: &mut PgConnection) -> Result<i64, StoreError> {
    let value: Option<i64> =
        sqlx::query_scalar("SELECT value FROM meta WHERE key = 'tokens_version'")
            .fetch_optional(&mut *conn)
            .await?;
    Ok(value.unwrap_or(0))
}

/// Stores a token, see [`create`].
struct CreateToken(NewToken);

#[async_trait]
impl WriteJob for CreateToken {
    type Output = TokenRecord;
    const OPERATION: &'static str = "storing an API token";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<TokenRecord>, StoreError> {
        Ok((create(conn, &self.0).await?, Vec::new()))
    }
}

/// Revokes a token by id, see [`revoke`].
struct RevokeToken(String);

#[async_trait]
impl WriteJob for RevokeToken {
    type Output = bool;
    const OPERATION: &'static str = "revoking an API token";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<bool>, StoreError> {
        Ok((revoke(conn, &self.0, &Timestamp::now()).await?, Vec::new()))
    }
}

#[async_trait]
impl Tokens for PostgresStore {
    async fn create_token(&self, token: NewToken) -> Result<TokenRecord, StoreError> {
        self.write(CreateToken(token)).await
    }

    async fn revoke_token(&self, id: &str) -> Result<bool, StoreError> {
        self.write(RevokeToken(id.to_string())).await
    }

    async fn list_tokens(&self) -> Result<Vec<TokenRecord>, StoreError> {
        let mut conn = self.pool.acquire().await.during("listing API tokens")?;
        list(&mut conn).await.during("listing API tokens")
    }

    async fn tokens_version(&self) -> Result<i64, StoreError> {
        let mut conn = self
            .pool
            .acquire()
            .await
            .during("reading the tokens version")?;
        version(&mut conn)
            .await
            .during("reading the tokens version")
    }
}

//! `POST /v1/tokens`, `GET /v1/tokens`, `DELETE /v1/tokens/{id}`: admins provision tokens
//! (an `hmi` token per car, say) without shell access. A secret appears once, in the answer
//! to its creation.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

use super::error::{ApiError, Problem};
use super::extract::JsonBody;
use super::parse::{self, Errors, Object};
use super::state::AppState;
use crate::auth::registry::check_binding;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::store::tokens::{NewToken, TokenRecord};

/// Body of a token creation.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct TokenRequest {
    role: Role,
    /// Required for `hmi`, refused otherwise.
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9._:-]{1,128}$")]
    user_id: Option<String>,
    /// A label for people, at most 200 characters.
    #[schema(max_length = 200)]
    name: Option<String>,
}

/// A created token, with its secret.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct CreatedToken {
    /// The token's record.
    #[serde(flatten)]
    pub record: TokenRecord,
    /// The bearer secret; shown only here.
    pub token: String,
}

/// Every token.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TokenList {
    /// Oldest first, revoked ones included.
    pub tokens: Vec<TokenRecord>,
}

/// Creates a token.
#[utoipa::path(post, path = "/v1/tokens", tag = "tokens", request_body = TokenRequest,
    responses(
        (status = 201, description = "Created; the secret is shown once", body = CreatedToken),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid fields", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn create(
    State(state): State<AppState>,
    JsonBody(body): JsonBody,
) -> Result<(StatusCode, Json<CreatedToken>), ApiError> {
    let mut errors = Errors::default();
    let Some(obj) = Object::new(&body, "", &["role", "user_id", "name"], &mut errors) else {
        return errors.finish(None);
    };
    let role = obj.required("role", &mut errors).and_then(|v| {
        let text = parse::string(v, "/role", "role", &mut errors)?;
        let role = Role::parse(text);
        if role.is_none() {
            errors.push(
                "/role",
                format!("role must be fleet, hmi, dashboard or admin, got {text:?}"),
            );
        }
        role
    });
    let user = obj
        .get("user_id")
        .and_then(|v| parse::user_id(v, "/user_id", &mut errors));
    let name = obj
        .get("name")
        .and_then(|v| parse::string(v, "/name", "name", &mut errors));
    if name.is_some_and(|n| n.chars().count() > 200) {
        errors.push("/name", "name must be at most 200 characters");
    }
    let role = errors.finish(role)?;
    check_binding(role, user.as_ref()).map_err(|e| ApiError::field("/user_id", e))?;
    let issued = crate::auth::token::generate().map_err(ApiError::Internal)?;
    let record = state
        .store
        .create_token(NewToken {
            id: issued.id.clone(),
            name: name.unwrap_or("").to_string(),
            role,
            user_id: user,
            secret_hash: issued.hash,
            created_at: Timestamp::now(),
        })
        .await?;
    state.tokens.refresh(state.store.as_ref()).await?;
    tracing::info!(token_id = %record.id, role = role.as_str(), "token created");
    Ok((
        StatusCode::CREATED,
        Json(CreatedToken {
            record,
            token: issued.secret,
        }),
    ))
}

/// Lists tokens (without secrets).
#[utoipa::path(get, path = "/v1/tokens", tag = "tokens",
    responses((status = 200, description = "Every token", body = TokenList)))]
pub async fn list(State(state): State<AppState>) -> Result<Json<TokenList>, ApiError> {
    Ok(Json(TokenList {
        tokens: state.store.list_tokens().await?,
    }))
}

/// Revokes a token; it is refused everywhere within a second.
#[utoipa::path(delete, path = "/v1/tokens/{id}", tag = "tokens",
    params(("id" = String, Path, description = "The token id")),
    responses(
        (status = 204, description = "Revoked (or already revoked)"),
        (status = 404, description = "No such token", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn revoke(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let revoked = state.store.revoke_token(&id).await?;
    if !revoked && !state.store.list_tokens().await?.iter().any(|t| t.id == id) {
        return Err(ApiError::NotFound(format!("no token has id {id:?}")));
    }
    state.tokens.refresh(state.store.as_ref()).await?;
    tracing::info!(token_id = %id, "token revoked");
    Ok(StatusCode::NO_CONTENT)
}

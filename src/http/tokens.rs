//! `POST /v1/tokens`, `GET /v1/tokens`, `DELETE /v1/tokens/{id}`: admins provision tokens
//! (an `hmi` token per car, say) without shell access. A secret appears once, in the answer
//! to its creation.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

use serde_json::Value;

use super::body::{Body, RequestBody};
use super::error::{ApiError, FieldError, Problem};
use super::parse::{self, Errors, Object};
use super::responses::{InvalidFields, MalformedJson, NotJson};
use super::state::AppState;
use crate::auth::registry::check_binding;
use crate::domain::ids::UserId;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::domain::token_name::TokenName;
use crate::store::tokens::{NewToken, TokenRecord};

/// Body of a token creation.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TokenRequest {
    /// What the token may call.
    pub role: Role,
    /// Required for `hmi`, refused otherwise.
    pub user_id: Option<UserId>,
    /// A label for people.
    pub name: Option<TokenName>,
}

impl RequestBody for TokenRequest {
    fn explain(value: &Value) -> Vec<FieldError> {
        let mut errors = Errors::default();
        let Some(obj) = Object::new(value, "", &["role", "user_id", "name"], &mut errors) else {
            return errors.into_vec();
        };
        if let Some(v) = obj.required("role", &mut errors)
            && let Some(text) = parse::string(v, "/role", "role", &mut errors)
            && Role::parse(text).is_none()
        {
            errors.push(
                "/role",
                format!("role must be fleet, hmi, dashboard or admin, got {text:?}"),
            );
        }
        if let Some(v) = obj.get("user_id") {
            parse::user_id(v, "/user_id", &mut errors);
        }
        if let Some(v) = obj.get("name")
            && let Some(text) = parse::string(v, "/name", "name", &mut errors)
            && let Err(e) = TokenName::parse(text)
        {
            errors.push("/name", e);
        }
        errors.into_vec()
    }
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
        (status = 400, response = inline(MalformedJson)),
        (status = 415, response = inline(NotJson)),
        (status = 422, response = inline(InvalidFields)),
    ))]
pub async fn create(
    State(state): State<AppState>,
    Body(body): Body<TokenRequest>,
) -> Result<(StatusCode, Json<CreatedToken>), ApiError> {
    let TokenRequest {
        role,
        user_id: user,
        name,
    } = body;
    check_binding(role, user.as_ref()).map_err(|e| ApiError::field("/user_id", e))?;
    let issued = crate::auth::token::generate().map_err(ApiError::Internal)?;
    let record = state
        .store
        .create_token(NewToken {
            id: issued.id.clone(),
            name: name.map_or_else(String::new, |n| n.as_str().to_string()),
            role,
            user_id: user,
            secret_hash: issued.hash,
            created_at: Timestamp::now(),
        })
        .await?;
    // The change has committed: a failed refresh is the background refresh's to repeat.
    if let Err(e) = state.tokens.refresh(state.store.as_ref()).await {
        tracing::warn!(error = %e.chain(), "could not refresh API tokens");
    }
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
    // The change has committed: a failed refresh is the background refresh's to repeat.
    if let Err(e) = state.tokens.refresh(state.store.as_ref()).await {
        tracing::warn!(error = %e.chain(), "could not refresh API tokens");
    }
    tracing::info!(token_id = %id, "token revoked");
    Ok(StatusCode::NO_CONTENT)
}

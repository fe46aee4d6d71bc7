//! The users: `GET /v1/users`, the list, and `DELETE /v1/users/{user_id}`, erasure.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Serialize;

use super::error::{ApiError, Problem};
use super::extract::{QueryParams, UserPath};
use super::models::{Accuracy, Status, accuracy_of, status_of};
use super::responses::{BadUserId, WritesUnavailable};
use super::state::AppState;
use crate::domain::ids::UserId;
use crate::store::users::UserPrefix;

/// One line of the user list.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct UserSummary {
    /// The user.
    pub user_id: String,
    /// Model status.
    pub status: Status,
    /// The published version.
    pub active_version: Option<i64>,
    /// Stored feedback events.
    pub feedback_events: i64,
    /// At the latest gate run.
    pub consistency_ratio: Option<f64>,
    /// Of the active version.
    pub accuracy: Accuracy,
}

/// `GET /v1/users`.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct UserPage {
    /// Sorted by user_id.
    pub users: Vec<UserSummary>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

/// Users sorted by id, with status and accuracy.
#[utoipa::path(
    get,
    path = "/v1/users",
    operation_id = "users",
    tag = "models",
    params(
        ("limit" = Option<u32>, Query, description = "Page size, 1 to 500 (default 50)", minimum = 1, maximum = 500),
        ("cursor" = Option<UserId>, Query, description = "next_cursor of the previous page"),
        ("prefix" = Option<String>, Query, description = "Only users whose id starts with this (the user-id alphabet, at most 128 characters)", max_length = 128, pattern = "^[A-Za-z0-9._:-]*$"),
    ),
    responses(
        (status = 200, description = "A page of users", body = UserPage),
        (status = 422, description = "Bad limit, cursor or prefix", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn list(
    State(state): State<AppState>,
    query: QueryParams,
) -> Result<Json<UserPage>, ApiError> {
    let limit = query.limit(50, 500)?;
    let after = match query.get("cursor") {
        None => None,
        // A seek position: any id the store may hold, older ones included.
        Some(text) => {
            Some(UserId::parse_stored(text).map_err(|e| ApiError::field("/cursor", e.detail))?)
        }
    };
    let prefix = UserPrefix::parse(query.get("prefix").unwrap_or(""))
        .map_err(|detail| ApiError::field("/prefix", detail))?;
    Ok(Json(page(&state, after.as_ref(), &prefix, limit).await?))
}

/// A page of at most `limit` users after `after` whose ids start with `prefix`: the list's
/// answer, which the dashboard's users page shows too.
pub async fn page(
    state: &AppState,
    after: Option<&UserId>,
    prefix: &UserPrefix,
    limit: u32,
) -> Result<UserPage, ApiError> {
    let rows = state.store.users(after, prefix, limit + 1).await?;
    let more = rows.len() > limit as usize;
    let page = &rows[..rows.len().min(limit as usize)];
    let ids: Vec<UserId> = page.iter().map(|r| r.user_id.clone()).collect();
    let demos = state.store.demonstrations(&ids).await?;
    let users: Vec<UserSummary> = page
        .iter()
        .zip(&demos)
        .map(|(r, (_, d))| UserSummary {
            user_id: r.user_id.to_string(),
            status: status_of(r.active.is_some(), r.gate.as_ref()),
            active_version: r.active.as_ref().map(|v| v.version),
            feedback_events: r.feedback_events,
            consistency_ratio: r.gate.as_ref().and_then(|g| g.consistency_ratio),
            accuracy: accuracy_of(r.active.as_ref(), d),
        })
        .collect();
    let next_cursor = if more {
        users.last().map(|u| u.user_id.clone())
    } else {
        None
    };
    Ok(UserPage { users, next_cursor })
}

/// Erases everything stored for the user; idempotent. A training running for the user finds
/// the user gone when it tries to publish and records nothing.
#[utoipa::path(
    delete,
    path = "/v1/users/{user_id}",
    tag = "users",
    params(("user_id" = UserId, Path, description = "The user")),
    responses(
        (status = 204, description = "Nothing is stored for the user any more"),
        (status = 422, response = inline(BadUserId)),
        (status = 503, response = inline(WritesUnavailable)),
    )
)]
pub async fn erase(
    State(state): State<AppState>,
    UserPath(user): UserPath,
) -> Result<StatusCode, ApiError> {
    let existed = state.store.erase_user(&user).await?;
    // The erasure revoked the user's hmi tokens; this process refuses them from now on,
    // others within their next refresh. The erasure has committed: a failed refresh is the
    // background refresh's to repeat, not the client's.
    if let Err(e) = state.tokens.refresh(state.store.as_ref()).await {
        tracing::warn!(error = %e.chain(), "could not refresh API tokens after an erasure");
    }
    tracing::info!(user_id = %user, existed, "user erased");
    Ok(StatusCode::NO_CONTENT)
}

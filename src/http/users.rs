//! `DELETE /v1/users/{user_id}`: erasure.

use axum::extract::State;
use axum::http::StatusCode;

use super::error::{ApiError, Problem};
use super::extract::UserPath;
use super::state::AppState;

/// Erases everything stored for the user; idempotent. A training running for the user finds
/// the user gone when it tries to publish and records nothing.
#[utoipa::path(
    delete,
    path = "/v1/users/{user_id}",
    tag = "users",
    params(("user_id" = String, Path, description = "The user", pattern = "^[A-Za-z0-9._:-]{1,128}$", min_length = 1, max_length = 128)),
    responses(
        (status = 204, description = "Nothing is stored for the user any more"),
        (status = 422, description = "Bad user_id", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The database cannot take writes now", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn erase(
    State(state): State<AppState>,
    UserPath(user): UserPath,
) -> Result<StatusCode, ApiError> {
    let existed = state.store.erase_user(&user).await?;
    tracing::info!(user_id = %user, existed, "user erased");
    Ok(StatusCode::NO_CONTENT)
}

//! The problem+json answers that several operations document, each described once. The
//! middleware's answers (`401`, `403`, `429`, `503` for shedding) are added to every
//! operation by the document's modifier in `http/mod.rs`.

use super::error::Problem;

/// Malformed JSON
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct MalformedJson(pub Problem);

/// Body too large
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct BodyTooLarge(pub Problem);

/// Not JSON
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct NotJson(pub Problem);

/// Invalid fields
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct InvalidFields(pub Problem);

/// Bad user_id
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct BadUserId(pub Problem);

/// Nothing stored for this user
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct UserNotFound(pub Problem);

/// The database cannot take writes now
#[derive(utoipa::ToResponse)]
#[response(content_type = "application/problem+json")]
pub struct WritesUnavailable(pub Problem);

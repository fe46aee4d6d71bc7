//! Our own extractors, so that every malformed request gets the same problem+json shape.

use std::borrow::Cow;

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::header;
use axum::http::request::Parts;
use serde_json::Value;

use http_body_util::LengthLimitError;

use super::BODY_LIMIT;
use super::error::ApiError;
use crate::domain::ids::UserId;

fn is_json(content_type: &str) -> bool {
    let essence = content_type.split(';').next().unwrap_or("").trim();
    let lower_starts = |prefix: &str| {
        essence
            .get(..prefix.len())
            .is_some_and(|p| p.eq_ignore_ascii_case(prefix))
    };
    let lower_ends = |suffix: &str| {
        essence
            .len()
            .checked_sub(suffix.len())
            .and_then(|at| essence.get(at..))
            .is_some_and(|s| s.eq_ignore_ascii_case(suffix))
    };
    essence.eq_ignore_ascii_case("application/json")
        || (lower_starts("application/") && lower_ends("+json"))
}

/// A JSON body's bytes, at most `LIMIT` of them, with the content type checked as for
/// [`JsonBody`]; for handlers that first try a typed parse of the common, valid case. The
/// limit is a type parameter rather than a router layer so that no layer is paid for per
/// request.
pub struct RawJson<const LIMIT: usize = BODY_LIMIT>(pub Bytes);

impl<const LIMIT: usize> RawJson<LIMIT> {
    /// The body as a [`Value`]; `400` when it does not parse.
    pub fn value(&self) -> Result<Value, ApiError> {
        serde_json::from_slice(&self.0)
            .map_err(|e| ApiError::Malformed(format!("the body is not valid JSON: {e}")))
    }
}

impl<S: Send + Sync, const LIMIT: usize> FromRequest<S> for RawJson<LIMIT> {
    type Rejection = ApiError;

    async fn from_request(req: Request, _: &S) -> Result<Self, ApiError> {
        let content_type = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        if !is_json(content_type) {
            return Err(ApiError::UnsupportedMediaType(format!(
                "Content-Type must be application/json, got {content_type:?}"
            )));
        }
        // A coded body (gzip, say) would read as malformed JSON; say what is refused instead.
        if let Some(coding) = req.headers().get(header::CONTENT_ENCODING) {
            let coding = coding.to_str().unwrap_or("").trim();
            if !coding.eq_ignore_ascii_case("identity") {
                return Err(ApiError::UnsupportedMediaType(format!(
                    "Content-Encoding {coding:?} is not supported: send the body uncoded"
                )));
            }
        }
        let declared = req
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok());
        if declared.is_some_and(|n| n > LIMIT as u64) {
            return Err(ApiError::TooLarge);
        }
        axum::body::to_bytes(req.into_body(), LIMIT)
            .await
            .map(RawJson)
            .map_err(|e| {
                let e = e.into_inner();
                if e.is::<LengthLimitError>() {
                    ApiError::TooLarge
                } else {
                    ApiError::Malformed(format!("the request body could not be read: {e}"))
                }
            })
    }
}

/// The `{user_id}` segment as sent: the fourth of every `/v1/users/{user_id}…` route.
fn raw_user_segment(path: &str) -> Option<&str> {
    path.split('/').nth(3)
}

/// The `{user_id}` segment percent-decoded, as axum's `Path` decodes it (the same crate
/// call); `None` when the path has no such segment or it does not decode to UTF-8. The
/// route guard and the handlers both read the user from here, so they cannot disagree on
/// whom a request names. Valid ids need no encoding: only an encoded one allocates.
pub fn user_segment(path: &str) -> Option<Cow<'_, str>> {
    let raw = raw_user_segment(path)?;
    if raw.contains('%') {
        percent_encoding::percent_decode_str(raw).decode_utf8().ok()
    } else {
        Some(Cow::Borrowed(raw))
    }
}

/// The `{user_id}` path segment, checked: `422` when it breaks the id rules.
pub struct UserPath(pub UserId);

impl<S: Send + Sync> FromRequestParts<S> for UserPath {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, ApiError> {
        let raw = user_segment(parts.uri.path()).ok_or_else(|| {
            ApiError::field(
                "/user_id",
                "user_id is not a valid path segment: it is not UTF-8 once percent-decoded"
                    .to_string(),
            )
        })?;
        // A POST may create the user: it takes only ids that are valid now. Reading and
        // erasing also reach users stored before ids of dots only were refused.
        let parsed = if parts.method == axum::http::Method::POST {
            UserId::parse(&raw)
        } else {
            UserId::parse_stored(&raw)
        };
        parsed
            .map(UserPath)
            .map_err(|e| ApiError::field("/user_id", e.detail))
    }
}

/// The query string as name/value pairs; unknown names are ignored by the handlers.
pub struct QueryParams(pub Vec<(String, String)>);

impl QueryParams {
    /// The value of `name`, if given.
    pub fn get(&self, name: &str) -> Option<&str> {
        self.0
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// `limit`: `default` when absent, else an integer in `1..=max`.
    pub fn limit(&self, default: u32, max: u32) -> Result<u32, ApiError> {
        match self.get("limit") {
            None => Ok(default),
            Some(text) => text
                .parse::<u32>()
                .ok()
                .filter(|n| (1..=max).contains(n))
                .ok_or_else(|| {
                    ApiError::field(
                        "/limit",
                        format!("limit must be an integer from 1 to {max}, got {text:?}"),
                    )
                }),
        }
    }
}

impl<S: Send + Sync> FromRequestParts<S> for QueryParams {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        axum::extract::Query::<Vec<(String, String)>>::from_request_parts(parts, state)
            .await
            .map(|q| QueryParams(q.0))
            .map_err(|e| {
                ApiError::field(
                    "",
                    format!("the query string is invalid: {}", e.body_text()),
                )
            })
    }
}

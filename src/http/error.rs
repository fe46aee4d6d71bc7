//! The one error type of the HTTP edge, rendered as RFC 9457 problem+json.
//!
//! Each variant maps to one status. A server-side failure answers with a generic detail and
//! is logged once, here, where it is turned into a response.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::store::StoreError;

/// One bad field of a request.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct FieldError {
    /// JSON pointer (RFC 6901) to the field, e.g. `/context/rear_gap_m`.
    pub pointer: String,
    /// The rule and the bad value.
    pub detail: String,
}

impl FieldError {
    /// A field error at `pointer`.
    pub fn new(pointer: impl Into<String>, detail: impl Into<String>) -> Self {
        Self {
            pointer: pointer.into(),
            detail: detail.into(),
        }
    }
}

/// An RFC 9457 problem document.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Problem {
    /// Identifies the kind of problem.
    #[serde(rename = "type")]
    pub kind: String,
    /// Short summary of the kind.
    pub title: String,
    /// The HTTP status.
    pub status: u16,
    /// What went wrong with this request.
    pub detail: String,
    /// Each bad field, for validation errors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub errors: Option<Vec<FieldError>>,
}

/// Everything a handler can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The body is not JSON (400).
    #[error("{0}")]
    Malformed(String),
    /// The body is JSON but breaks a rule (422).
    #[error("the request has invalid fields")]
    Invalid(Vec<FieldError>),
    /// Not `application/json` (415).
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// Body over the limit (413).
    #[error("the request body is over the limit (64 KiB; 1 MiB for the batch route)")]
    TooLarge,
    /// Nothing at this path (404).
    #[error("{0}")]
    NotFound(String),
    /// The event id or decision was used before with other fields (409).
    #[error("{0}")]
    Conflict(String),
    /// The database cannot take the request now (503 with Retry-After).
    #[error("{0}")]
    Unavailable(String),
    /// A bug or corrupted data (500); the detail is logged, not returned.
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    /// One bad field.
    pub fn field(pointer: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::Invalid(vec![FieldError::new(pointer, detail)])
    }

    /// The status it answers with.
    pub fn status(&self) -> StatusCode {
        match self {
            Self::Malformed(_) => StatusCode::BAD_REQUEST,
            Self::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::TooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Closed => Self::Unavailable("the service is shutting down".into()),
            e if e.is_corrupt() => Self::Internal(e.chain()),
            e => Self::Unavailable(e.chain()),
        }
    }
}

/// The problem type URI and title of a status.
pub fn problem_kind(status: StatusCode) -> (&'static str, &'static str) {
    match status.as_u16() {
        400 => ("urn:tactician:problem:malformed-json", "Malformed JSON"),
        401 => ("urn:tactician:problem:unauthorized", "Unauthorized"),
        403 => ("urn:tactician:problem:forbidden", "Forbidden"),
        404 => ("urn:tactician:problem:not-found", "Not found"),
        405 => (
            "urn:tactician:problem:method-not-allowed",
            "Method not allowed",
        ),
        408 => ("urn:tactician:problem:timeout", "Request timeout"),
        409 => ("urn:tactician:problem:conflict", "Conflict"),
        413 => ("urn:tactician:problem:too-large", "Payload too large"),
        415 => (
            "urn:tactician:problem:unsupported-media-type",
            "Unsupported media type",
        ),
        422 => ("urn:tactician:problem:validation", "Validation failed"),
        429 => ("urn:tactician:problem:rate-limited", "Too many requests"),
        503 => ("urn:tactician:problem:unavailable", "Service unavailable"),
        _ => ("urn:tactician:problem:internal", "Internal error"),
    }
}

/// A problem+json response.
pub fn problem_response(
    status: StatusCode,
    detail: String,
    errors: Option<Vec<FieldError>>,
) -> Response {
    let (kind, title) = problem_kind(status);
    let body = Problem {
        kind: kind.to_string(),
        title: title.to_string(),
        status: status.as_u16(),
        detail,
        errors,
    };
    let text = serde_json::to_vec(&body).unwrap_or_default();
    let mut response = (status, text).into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/problem+json"),
    );
    if status == StatusCode::SERVICE_UNAVAILABLE {
        headers.insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
    }
    response
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        match self {
            Self::Invalid(errors) => {
                let detail = errors
                    .iter()
                    .map(|e| {
                        format!(
                            "{}: {}",
                            if e.pointer.is_empty() {
                                "/"
                            } else {
                                &e.pointer
                            },
                            e.detail
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ");
                problem_response(status, detail, Some(errors))
            }
            Self::Internal(detail) => {
                tracing::error!(error = %detail, "internal error");
                problem_response(status, "an internal error occurred".into(), None)
            }
            Self::Unavailable(detail) => {
                tracing::warn!(error = %detail, "store unavailable");
                problem_response(
                    status,
                    "the database cannot take requests right now; retry shortly".into(),
                    None,
                )
            }
            other => problem_response(status, other.to_string(), None),
        }
    }
}

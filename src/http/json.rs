//! JSON response bodies written into a buffer sized up front.
//!
//! axum's `Json` starts from 128 bytes and grows by reallocating; a decision is about 330
//! bytes and a batch of them a multiple, so the hot answers ask for their size once.

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use super::error::ApiError;

/// A `200` JSON answer whose body is expected to take about `capacity` bytes.
pub fn sized<T: Serialize>(value: &T, capacity: usize) -> Result<Response, ApiError> {
    let mut body = Vec::with_capacity(capacity);
    serde_json::to_writer(&mut body, value)
        .map_err(|e| ApiError::Internal(format!("encoding the answer: {e}")))?;
    let mut response = body.into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    Ok(response)
}

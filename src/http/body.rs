//! Request bodies: one type per body, documented in the OpenAPI document and deserialised
//! from the request, so the document and the parser cannot drift. A body that does not
//! deserialise is explained field by field (`explain`, built on [`super::parse`]), every bad
//! field named by its JSON pointer; a property test holds the two to the same verdict on
//! every body (`body/tests.rs`).

use axum::extract::{FromRequest, Request};
use serde::de::DeserializeOwned;
use serde_json::Value;

use super::BODY_LIMIT;
use super::error::{ApiError, FieldError};
use super::extract::RawJson;
use crate::domain::action::Reward;

/// A request body type.
pub trait RequestBody: DeserializeOwned + Sized {
    /// The body deserialised from its bytes; the common case, so no intermediate tree.
    fn parse(bytes: &[u8]) -> Result<Self, serde_json::Error> {
        serde_json::from_slice(bytes)
    }

    /// Every bad field of a JSON value that [`RequestBody::parse`] refuses; empty for one it
    /// accepts.
    fn explain(value: &Value) -> Vec<FieldError>;
}

/// Extracts a [`RequestBody`]: `415` for another content type, `413` over `LIMIT` bytes,
/// `400` for malformed JSON, `422` naming every bad field.
pub struct Body<T, const LIMIT: usize = BODY_LIMIT>(pub T);

impl<S: Send + Sync, T: RequestBody, const LIMIT: usize> FromRequest<S> for Body<T, LIMIT> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let raw = RawJson::<LIMIT>::from_request(req, state).await?;
        match T::parse(&raw.0) {
            Ok(body) => Ok(Body(body)),
            Err(_) => Err(refusal::<T>(&raw.value()?)),
        }
    }
}

/// The `422` for a JSON value that is not a `T`.
fn refusal<T: RequestBody>(value: &Value) -> ApiError {
    let mut errors = T::explain(value);
    if errors.is_empty() {
        // Unreachable while the property test holds; a vague answer beats a wrong one.
        errors.push(FieldError::new("", "the request is invalid"));
    }
    ApiError::Invalid(errors)
}

/// Parses `bytes` as a JSON value with every `null` member of an object removed: an optional
/// field sent as `null` counts as absent, also where serde would see a field (untagged
/// enums, which refuse unknown fields before they look at values).
pub fn parse_without_nulls<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, serde_json::Error> {
    let mut value: Value = serde_json::from_slice(bytes)?;
    if let Value::Object(map) = &mut value {
        map.retain(|_, v| !v.is_null());
    }
    serde_json::from_value(value)
}

/// A reward as the API takes it: the number 1 or -1, also written `1.0` or `-1.0`.
pub fn reward<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Reward, D::Error> {
    let value = <f64 as serde::Deserialize>::deserialize(deserializer)?;
    if value == 1.0 {
        Ok(Reward::Agree)
    } else if value == -1.0 {
        Ok(Reward::Disagree)
    } else {
        Err(serde::de::Error::custom(format!(
            "reward must be 1 or -1, got {value}"
        )))
    }
}

#[cfg(test)]
mod tests;

//! Request bodies: one type per body, documented in the OpenAPI document and deserialised
//! from the request, so the document and the parser cannot drift. A body that does not
//! deserialise is explained field by field (`explain`, built on [`super::parse`]), every bad
//! field named by its JSON pointer; a property test holds the two to the same verdict on
//! every body (`body/tests.rs`).

use std::cell::RefCell;
use std::collections::HashSet;

use axum::extract::{FromRequest, Request};
use serde::de::{DeserializeOwned, DeserializeSeed, MapAccess, SeqAccess, Visitor};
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
            Err(_) => Err(refusal::<T>(&raw.0, &raw.value()?)),
        }
    }
}

/// The `422` for a body that is not a `T`: its repeated keys, then what `T` finds wrong.
fn refusal<T: RequestBody>(bytes: &[u8], value: &Value) -> ApiError {
    let mut errors: Vec<FieldError> = repeated_key(bytes)
        .map(|(pointer, key)| FieldError::new(pointer, format!("{key} is given more than once")))
        .into_iter()
        .collect();
    errors.extend(T::explain(value));
    if errors.is_empty() {
        // Unreachable while the property test holds; a vague answer beats a wrong one.
        errors.push(FieldError::new("", "the request is invalid"));
    }
    ApiError::Invalid(errors)
}

/// Parses `bytes` as a JSON value with every `null` member of an object removed: an optional
/// field sent as `null` counts as absent, also where serde would see a field (untagged
/// enums, which refuse unknown fields before they look at values). A JSON value keeps the
/// last of repeated keys, so a body that repeats one is refused first.
pub fn parse_without_nulls<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, serde_json::Error> {
    if let Some((_, key)) = repeated_key(bytes) {
        return Err(serde::de::Error::custom(format!(
            "{key} is given more than once"
        )));
    }
    let mut value: Value = serde_json::from_slice(bytes)?;
    if let Value::Object(map) = &mut value {
        map.retain(|_, v| !v.is_null());
    }
    serde_json::from_value(value)
}

/// The first key that an object in the JSON `bytes` repeats: its pointer and the key.
/// Derived types refuse a repeated field themselves; a JSON value would keep the last.
pub fn repeated_key(bytes: &[u8]) -> Option<(String, String)> {
    let found = RefCell::new(None);
    let walk = Walk {
        pointer: String::new(),
        found: &found,
    };
    // Malformed JSON is the caller's to report.
    walk.deserialize(&mut serde_json::Deserializer::from_slice(bytes))
        .ok()?;
    found.into_inner()
}

/// Visits every value of a JSON document, noting the first repeated key.
struct Walk<'a> {
    pointer: String,
    found: &'a RefCell<Option<(String, String)>>,
}

impl<'de> DeserializeSeed<'de> for Walk<'_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Walk<'_> {
    type Value = ();

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        Ok(())
    }
    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        Ok(())
    }
    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        Ok(())
    }
    fn visit_f64<E>(self, _: f64) -> Result<(), E> {
        Ok(())
    }
    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        Ok(())
    }
    fn visit_unit<E>(self) -> Result<(), E> {
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut index = 0usize;
        loop {
            let item = Walk {
                pointer: format!("{}/{index}", self.pointer),
                found: self.found,
            };
            if seq.next_element_seed(item)?.is_none() {
                return Ok(());
            }
            index += 1;
        }
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut keys = HashSet::new();
        while let Some(key) = map.next_key::<String>()? {
            let pointer = format!("{}/{}", self.pointer, super::parse::escape(&key));
            if !keys.insert(key.clone()) {
                let mut found = self.found.borrow_mut();
                if found.is_none() {
                    *found = Some((pointer.clone(), key));
                }
            }
            map.next_value_seed(Walk {
                pointer,
                found: self.found,
            })?;
        }
        Ok(())
    }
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

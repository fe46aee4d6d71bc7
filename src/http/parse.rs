//! Turning request JSON into domain values, collecting every bad field with its pointer.
//!
//! Handlers call these before anything else, so the rest of the service only sees valid
//! values. An optional field given as `null` counts as absent.

use serde_json::{Map, Value};

use super::error::{ApiError, FieldError};
use crate::domain::action::{Action, Reward};
use crate::domain::context::{Context, FEATURES, N_FEATURES};
use crate::domain::ids::{EventId, UserId};
use crate::domain::timestamp::Timestamp;

/// Escapes a key for a JSON pointer (RFC 6901).
pub fn escape(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

/// Collects field errors while a request is parsed.
#[derive(Default)]
pub struct Errors(Vec<FieldError>);

impl Errors {
    /// Records a bad field.
    pub fn push(&mut self, pointer: impl Into<String>, detail: impl Into<String>) {
        self.0.push(FieldError::new(pointer, detail));
    }

    /// The bad fields recorded.
    pub fn into_vec(self) -> Vec<FieldError> {
        self.0
    }

    /// `Ok(value)` when nothing was recorded.
    pub fn finish<T>(self, value: Option<T>) -> Result<T, ApiError> {
        match value {
            Some(v) if self.0.is_empty() => Ok(v),
            _ if self.0.is_empty() => Err(ApiError::field("", "the request is invalid")),
            _ => Err(ApiError::Invalid(self.0)),
        }
    }
}

/// A JSON object with a known set of fields.
pub struct Object<'a> {
    map: &'a Map<String, Value>,
    base: String,
}

impl<'a> Object<'a> {
    /// Checks that `value` is an object with only `allowed` fields.
    pub fn new(
        value: &'a Value,
        base: &str,
        allowed: &[&str],
        errors: &mut Errors,
    ) -> Option<Self> {
        let Some(map) = value.as_object() else {
            errors.push(base, format!("must be a JSON object, got {}", kind(value)));
            return None;
        };
        for key in map.keys() {
            if !allowed.contains(&key.as_str()) {
                errors.push(
                    format!("{base}/{}", escape(key)),
                    format!("unknown field {key:?}"),
                );
            }
        }
        Some(Self {
            map,
            base: base.to_string(),
        })
    }

    /// The pointer of a field.
    pub fn pointer(&self, name: &str) -> String {
        format!("{}/{}", self.base, escape(name))
    }

    /// A field's value; `null` counts as absent.
    pub fn get(&self, name: &str) -> Option<&'a Value> {
        self.map.get(name).filter(|v| !v.is_null())
    }

    /// A required field, recording an error when absent.
    pub fn required(&self, name: &str, errors: &mut Errors) -> Option<&'a Value> {
        let v = self.get(name);
        if v.is_none() {
            errors.push(self.pointer(name), format!("{name} is required"));
        }
        v
    }
}

/// The JSON type of a value, for messages.
pub fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// A context object with every feature of [`FEATURES`].
pub fn context(value: &Value, base: &str, errors: &mut Errors) -> Option<Context> {
    let names: Vec<&str> = FEATURES.iter().map(|f| f.name).collect();
    let obj = Object::new(value, base, &names, errors)?;
    let mut values = [0.0; N_FEATURES];
    let mut complete = true;
    for (slot, f) in values.iter_mut().zip(&FEATURES) {
        match obj.required(f.name, errors) {
            Some(Value::Number(n)) => match n.as_f64() {
                Some(x) => *slot = x,
                None => {
                    errors.push(
                        obj.pointer(f.name),
                        format!("{} must be a finite number", f.name),
                    );
                    complete = false;
                }
            },
            Some(other) => {
                errors.push(
                    obj.pointer(f.name),
                    format!("{} must be a number, got {}", f.name, kind(other)),
                );
                complete = false;
            }
            None => complete = false,
        }
    }
    if !complete {
        return None;
    }
    match Context::new(values) {
        Ok(c) => Some(c),
        Err(bad) => {
            for e in bad {
                errors.push(obj.pointer(e.field()), e.to_string());
            }
            None
        }
    }
}

/// A boolean.
pub fn boolean(value: &Value, pointer: &str, name: &str, errors: &mut Errors) -> Option<bool> {
    let b = value.as_bool();
    if b.is_none() {
        errors.push(
            pointer,
            format!("{name} must be a boolean, got {}", kind(value)),
        );
    }
    b
}

/// A string.
pub fn string<'a>(
    value: &'a Value,
    pointer: &str,
    name: &str,
    errors: &mut Errors,
) -> Option<&'a str> {
    let s = value.as_str();
    if s.is_none() {
        errors.push(
            pointer,
            format!("{name} must be a string, got {}", kind(value)),
        );
    }
    s
}

/// An arm name.
pub fn action(value: &Value, pointer: &str, errors: &mut Errors) -> Option<Action> {
    let text = string(value, pointer, "action", errors)?;
    let a = Action::parse(text);
    if a.is_none() {
        errors.push(
            pointer,
            format!("action must be \"lane_change\" or \"lane_keep\", got {text:?}"),
        );
    }
    a
}

/// A reward: exactly 1 or -1.
pub fn reward(value: &Value, pointer: &str, errors: &mut Errors) -> Option<Reward> {
    let r = value.as_f64().and_then(|x| {
        if x == 1.0 {
            Some(Reward::Agree)
        } else if x == -1.0 {
            Some(Reward::Disagree)
        } else {
            None
        }
    });
    if r.is_none() {
        errors.push(pointer, format!("reward must be 1 or -1, got {value}"));
    }
    r
}

/// An event id.
pub fn event_id(value: &Value, pointer: &str, errors: &mut Errors) -> Option<EventId> {
    let text = string(value, pointer, "event_id", errors)?;
    EventId::parse(text)
        .map_err(|e| errors.push(pointer, e.detail))
        .ok()
}

/// A user id.
pub fn user_id(value: &Value, pointer: &str, errors: &mut Errors) -> Option<UserId> {
    let text = string(value, pointer, "user_id", errors)?;
    UserId::parse(text)
        .map_err(|e| errors.push(pointer, e.detail))
        .ok()
}

/// An RFC 3339 timestamp.
pub fn timestamp(
    value: &Value,
    pointer: &str,
    name: &str,
    errors: &mut Errors,
) -> Option<Timestamp> {
    let text = string(value, pointer, name, errors)?;
    Timestamp::parse(text)
        .map_err(|e| errors.push(pointer, format!("{name} {e}")))
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn names_every_bad_context_field() {
        let mut errors = Errors::default();
        let v = json!({"front_gap_m": "x", "rear_gap_m": -1, "extra/field": 1});
        assert!(context(&v, "/context", &mut errors).is_none());
        let pointers: Vec<_> = errors.0.iter().map(|e| e.pointer.as_str()).collect();
        assert_eq!(
            pointers,
            [
                "/context/extra~1field",
                "/context/front_gap_m",
                "/context/rear_speed_kph"
            ]
        );
        let mut errors = Errors::default();
        let v = json!({"front_gap_m": 1, "rear_gap_m": -1, "rear_speed_kph": 401});
        assert!(context(&v, "/context", &mut errors).is_none());
        assert_eq!(
            errors.0[0].detail,
            "rear_gap_m must be between 0 and 1000, got -1"
        );
        assert_eq!(errors.0[1].pointer, "/context/rear_speed_kph");
    }

    #[test]
    fn rewards_are_exactly_one_or_minus_one() {
        let mut errors = Errors::default();
        assert_eq!(
            reward(&json!(1), "/reward", &mut errors),
            Some(Reward::Agree)
        );
        assert_eq!(
            reward(&json!(-1.0), "/reward", &mut errors),
            Some(Reward::Disagree)
        );
        assert!(errors.0.is_empty());
        assert_eq!(reward(&json!(0), "/reward", &mut errors), None);
        assert_eq!(reward(&json!("1"), "/reward", &mut errors), None);
        assert_eq!(errors.0.len(), 2);
    }
}

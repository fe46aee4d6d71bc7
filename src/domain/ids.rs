//! Identifiers that cross the API: user ids and event ids.

use std::fmt;

use compact_str::CompactString;

/// Longest accepted identifier.
pub const MAX_ID_LEN: usize = 128;

fn check(kind: &'static str, text: &str) -> Result<(), IdError> {
    check_stored(kind, text)?;
    // `.` and `..` would be path segments of their own in a URL.
    if text.chars().all(|c| c == '.') {
        return Err(IdError {
            kind,
            detail: format!("{kind} must not consist of dots only, got {text:?}"),
        });
    }
    Ok(())
}

/// The rules an id stored before ids of dots only were refused still meets.
fn check_stored(kind: &'static str, text: &str) -> Result<(), IdError> {
    let len = text.chars().count();
    if !(1..=MAX_ID_LEN).contains(&len) {
        return Err(IdError {
            kind,
            detail: format!("{kind} must be 1 to {MAX_ID_LEN} characters long, got {len}"),
        });
    }
    if let Some(bad) = text
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | ':' | '-')))
    {
        return Err(IdError {
            kind,
            detail: format!("{kind} may only contain A-Z a-z 0-9 . _ : -, got {bad:?}"),
        });
    }
    Ok(())
}

/// A refused identifier.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{detail}")]
pub struct IdError {
    /// `user_id` or `event_id`.
    pub kind: &'static str,
    /// The rule and the value.
    pub detail: String,
}

macro_rules! id_type {
    ($name:ident, $kind:literal, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub struct $name(CompactString);

        impl $name {
            /// Checks length (1–128) and alphabet (`[A-Za-z0-9._:-]`).
            pub fn parse(text: &str) -> Result<Self, IdError> {
                check($kind, text).map(|()| Self(CompactString::new(text)))
            }

            /// An id read back from storage: the rules of [`Self::parse`] but the one that
            /// came later (not dots only), so that data stored before it stays readable.
            pub fn parse_stored(text: &str) -> Result<Self, IdError> {
                check_stored($kind, text).map(|()| Self(CompactString::new(text)))
            }

            /// Checks the rules without keeping the text.
            pub fn check(text: &str) -> Result<(), IdError> {
                check($kind, text)
            }

            /// The identifier's text.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                serializer.serialize_str(&self.0)
            }
        }

        /// Refuses what [`Self::parse`] refuses, with its message.
        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                struct Text;
                impl serde::de::Visitor<'_> for Text {
                    type Value = $name;
                    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                        f.write_str(concat!("a ", $kind))
                    }
                    fn visit_str<E: serde::de::Error>(self, text: &str) -> Result<$name, E> {
                        $name::parse(text).map_err(E::custom)
                    }
                }
                deserializer.deserialize_str(Text)
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }
    };
}

id_type!(
    UserId,
    "user_id",
    "A user: 1–128 characters of `[A-Za-z0-9._:-]`."
);
id_type!(
    EventId,
    "event_id",
    "An event, unique per user; same alphabet as [`UserId`]."
);

impl std::borrow::Borrow<str> for UserId {
    fn borrow(&self) -> &str {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_the_alphabet_and_refuses_anything_else() {
        assert!(UserId::parse("car-42:driver_1.a").is_ok());
        assert!(UserId::parse(&"a".repeat(128)).is_ok());
        assert!(UserId::parse(&"a".repeat(129)).is_err());
        assert!(UserId::parse("").is_err());
        let e = EventId::parse("a b").unwrap_err();
        assert_eq!(e.kind, "event_id");
        assert!(e.detail.contains("' '"), "{}", e.detail);
        assert!(UserId::parse("ü").is_err());
        for dots in [".", "..", "..."] {
            let e = UserId::parse(dots).unwrap_err();
            assert!(e.detail.contains("dots only"), "{}", e.detail);
        }
        assert!(EventId::parse("..a").is_ok());
        assert!(UserId::parse_stored("..").is_ok(), "stored before the rule");
    }
}

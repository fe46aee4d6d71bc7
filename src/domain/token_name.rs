//! An API token's name: a label for people, shown by `tactician token list` and the API.

use serde::Deserialize;

/// A label for people: at most 200 characters, none of them control characters (a name is
/// printed in `tactician token list`).
#[derive(Debug, Clone, PartialEq, Eq, utoipa::ToSchema)]
#[schema(value_type = String, max_length = 200)]
pub struct TokenName(String);

impl TokenName {
    /// The longest label, in characters.
    pub const MAX_CHARS: usize = 200;

    /// The name's text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Checks the length and the characters.
    pub fn parse(text: &str) -> Result<Self, String> {
        if text.chars().count() > Self::MAX_CHARS {
            return Err(format!(
                "name must be at most {} characters",
                Self::MAX_CHARS
            ));
        }
        if let Some(bad) = text.chars().find(|c| c.is_control()) {
            return Err(format!(
                "name must not contain control characters, got {bad:?}"
            ));
        }
        Ok(Self(text.to_string()))
    }
}

impl<'de> Deserialize<'de> for TokenName {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        TokenName::parse(&text).map_err(serde::de::Error::custom)
    }
}

//! Which policy chose a served decision: stored with feedback, shown in answers.

use serde::Serialize;

/// Where a served decision came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PolicySource {
    /// The user's own published model.
    Personal,
    /// The population model.
    Population,
    /// No model: `lane_keep`.
    Default,
}

impl PolicySource {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Personal => "personal",
            Self::Population => "population",
            Self::Default => "default",
        }
    }

    /// Parses the wire name.
    pub fn parse(text: &str) -> Option<Self> {
        [Self::Personal, Self::Population, Self::Default]
            .into_iter()
            .find(|s| s.as_str() == text)
    }
}

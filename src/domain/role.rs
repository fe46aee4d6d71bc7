//! The role an API token grants; what each role may call is decided in `crate::auth`.

use serde::{Deserialize, Serialize};

/// A token's role.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Vehicle fleets: decisions.
    Fleet,
    /// An in-car front end, bound to one user.
    Hmi,
    /// Read-only dashboards.
    Dashboard,
    /// Everything.
    Admin,
}

impl Role {
    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Fleet => "fleet",
            Self::Hmi => "hmi",
            Self::Dashboard => "dashboard",
            Self::Admin => "admin",
        }
    }

    /// Parses the stored name.
    pub fn parse(text: &str) -> Option<Self> {
        [Self::Fleet, Self::Hmi, Self::Dashboard, Self::Admin]
            .into_iter()
            .find(|r| r.as_str() == text)
    }
}

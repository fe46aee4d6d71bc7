//! The two arms of the bandit and the user's reward.

use serde::{Deserialize, Serialize};

/// An arm: what the car does behind a slower vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Initiate a lane change now (a = 0 in the paper).
    LaneChange,
    /// Keep the lane (a = 1 in the paper).
    LaneKeep,
}

impl Action {
    /// Both arms, in the paper's index order.
    pub const ALL: [Action; 2] = [Action::LaneChange, Action::LaneKeep];

    /// The paper's index a: the network output for this arm.
    pub fn index(self) -> usize {
        match self {
            Self::LaneChange => 0,
            Self::LaneKeep => 1,
        }
    }

    /// The other arm.
    pub fn other(self) -> Self {
        match self {
            Self::LaneChange => Self::LaneKeep,
            Self::LaneKeep => Self::LaneChange,
        }
    }

    /// The wire name (`lane_change` / `lane_keep`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::LaneChange => "lane_change",
            Self::LaneKeep => "lane_keep",
        }
    }

    /// Parses the wire name.
    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.as_str() == text)
    }
}

/// The user's yes/no feedback on an action: `1` agrees, `-1` disagrees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reward {
    /// The user agrees with the action (`1`).
    Agree,
    /// The user disagrees (`-1`; the paper's "r = 0").
    Disagree,
}

impl Reward {
    /// r as it enters the objective.
    pub fn value(self) -> f64 {
        match self {
            Self::Agree => 1.0,
            Self::Disagree => -1.0,
        }
    }

    /// The wire integer.
    pub fn as_i64(self) -> i64 {
        match self {
            Self::Agree => 1,
            Self::Disagree => -1,
        }
    }

    /// Parses the wire integer; anything but 1 and −1 is refused.
    pub fn from_i64(value: i64) -> Option<Self> {
        match value {
            1 => Some(Self::Agree),
            -1 => Some(Self::Disagree),
            _ => None,
        }
    }

    /// The implied true action (`docs/decision-space.md`): the action if the user agreed,
    /// else the other arm.
    pub fn implied_action(self, action: Action) -> Action {
        match self {
            Self::Agree => action,
            Self::Disagree => action.other(),
        }
    }
}

impl Serialize for Reward {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_i64(self.as_i64())
    }
}

impl<'de> Deserialize<'de> for Reward {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let value = i64::deserialize(deserializer)?;
        Reward::from_i64(value)
            .ok_or_else(|| serde::de::Error::custom(format!("reward must be 1 or -1, got {value}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn implied_action_is_the_action_on_agreement_and_the_other_arm_otherwise() {
        assert_eq!(
            Reward::Agree.implied_action(Action::LaneChange),
            Action::LaneChange
        );
        assert_eq!(
            Reward::Disagree.implied_action(Action::LaneChange),
            Action::LaneKeep
        );
        assert_eq!(
            Reward::Disagree.implied_action(Action::LaneKeep),
            Action::LaneChange
        );
    }

    #[test]
    fn wire_forms_round_trip_and_refuse_other_values() {
        assert_eq!(
            serde_json::to_string(&Action::LaneKeep).unwrap(),
            "\"lane_keep\""
        );
        assert_eq!(Action::parse("lane_change"), Some(Action::LaneChange));
        assert_eq!(Action::parse("left"), None);
        assert_eq!(
            serde_json::from_str::<Reward>("-1").unwrap(),
            Reward::Disagree
        );
        assert!(serde_json::from_str::<Reward>("0").is_err());
        assert!(serde_json::from_str::<Reward>("1.0").is_err());
    }
}

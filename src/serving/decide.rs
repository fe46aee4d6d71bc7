//! Choosing an arm for a user in a context, and the decision id that records it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

use super::cache::{Lookup, PolicyCache};
use super::token::{DecisionClaims, TokenKey};
use crate::domain::action::Action;
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::learn::network::Scores;
use crate::store::types::{PolicySource, ServedPolicy};
use crate::store::{Store, StoreError};

/// Which policy answered.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PolicyRef {
    /// `personal`, `population` or `default`.
    pub source: PolicySource,
    /// The model's version; null for the default.
    pub model_version: Option<i64>,
}

/// The network's outputs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ScoresBody {
    /// Estimated probability of positive feedback for a lane change.
    pub lane_change: f64,
    /// Estimated probability of positive feedback for keeping the lane.
    pub lane_keep: f64,
}

/// A decision as the API returns it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Decision {
    /// Self-contained, authenticated id; post it back with the user's feedback.
    pub decision_id: String,
    /// The user.
    #[schema(value_type = String)]
    pub user_id: UserId,
    /// The chosen arm.
    pub action: Action,
    /// The policy's outputs; null when no model exists.
    pub scores: Option<ScoresBody>,
    /// Probability with which the arm was chosen: 1, or 0.5 when exploring.
    pub propensity: f64,
    /// Whether the arm was drawn uniformly at random.
    pub explored: bool,
    /// Which policy answered.
    pub policy: PolicyRef,
}

/// The decision path.
pub struct Decider {
    cache: Arc<PolicyCache>,
    store: Arc<dyn Store>,
    key: TokenKey,
    nonce: AtomicU64,
}

/// SplitMix64: turns the nonce counter into well-spread values.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The arm an exploring decision with this nonce takes: uniform, and replayable from the id.
pub fn explored_arm(nonce: u64) -> Action {
    if mix(nonce) & 1 == 0 {
        Action::LaneChange
    } else {
        Action::LaneKeep
    }
}

impl Decider {
    /// A decider over the cache, falling back to the store while the cache is cold.
    pub fn new(
        cache: Arc<PolicyCache>,
        store: Arc<dyn Store>,
        key: TokenKey,
        nonce_seed: u64,
    ) -> Self {
        Self {
            cache,
            store,
            key,
            nonce: AtomicU64::new(nonce_seed),
        }
    }

    /// The key that checks decision ids.
    pub fn key(&self) -> &TokenKey {
        &self.key
    }

    /// The policy that serves `user`: personal, else population, else none.
    pub async fn policy_for(
        &self,
        user: &UserId,
    ) -> Result<Option<(PolicySource, ServedPolicy)>, StoreError> {
        let personal = match self.cache.personal(user.as_str()) {
            Lookup::Hit(p) => Some(p),
            Lookup::Absent => None,
            Lookup::Unknown => {
                let loaded = self.store.active_policy(user).await?;
                if let Some(p) = loaded {
                    self.cache.load(user, p);
                }
                loaded
            }
        };
        Ok(personal.map(|p| (PolicySource::Personal, p)).or_else(|| {
            self.cache
                .population()
                .map(|p| (PolicySource::Population, p))
        }))
    }

    /// Decides for `user` in `context`.
    pub async fn decide(
        &self,
        user: &UserId,
        context: Context,
        explore: bool,
    ) -> Result<Decision, StoreError> {
        let served = self.policy_for(user).await?;
        let nonce = mix(self.nonce.fetch_add(1, Ordering::Relaxed));
        let scores: Option<Scores> = served.map(|(_, p)| p.policy.scores(&context));
        let policy_action = scores.map_or(Action::LaneKeep, |s| s.decision());
        let action = if explore {
            explored_arm(nonce)
        } else {
            policy_action
        };
        let (source, model_version) = match served {
            Some((source, p)) => (source, Some(p.version)),
            None => (PolicySource::Default, None),
        };
        let claims = DecisionClaims {
            issued_ms: Timestamp::unix_ms_now(),
            nonce,
            context,
            action,
            explored: explore,
            source,
            model_version,
        };
        Ok(Decision {
            decision_id: self.key.issue(user, &claims),
            user_id: user.clone(),
            action,
            scores: scores.map(|s| ScoresBody {
                lane_change: s.lane_change,
                lane_keep: s.lane_keep,
            }),
            propensity: claims.propensity(),
            explored: explore,
            policy: PolicyRef {
                source,
                model_version,
            },
        })
    }
}

//! Choosing an arm for a user in a context, and the decision id that records it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use serde::Serialize;

use super::cache::{Lookup, PolicyCache};
use super::decision_id::{DecisionClaims, DecisionKey};
use super::envelope::{Constraint, Envelope};
use super::exploration::{Choice, Exploration, Strategy};
use crate::domain::action::Action;
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;
use crate::domain::timestamp::Timestamp;
use crate::learn::ensemble::Votes;
use crate::learn::network::Scores;
use crate::store::models::ServedPolicy;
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
    /// Probability with which the strategy chose this arm: 1 for a greedy or constrained
    /// decision.
    pub propensity: f64,
    /// Whether the arm came from the strategy's random draw.
    pub explored: bool,
    /// What chose the arm: `greedy`, `uniform`, `epsilon` or `thompson`.
    pub strategy: Strategy,
    /// Whether the safety envelope forced `lane_keep`.
    pub constrained: bool,
    /// The limit it met; null when not constrained.
    pub constraint: Option<Constraint>,
    /// Which policy answered.
    pub policy: PolicyRef,
}

/// The decision path's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionSettings {
    /// What `explore: true` asks for.
    pub exploration: Exploration,
    /// The limits no decision crosses.
    pub envelope: Envelope,
}

/// The arm for a context: the policy's (`greedy`; `None` without a model), or the
/// exploration strategy's when the request asks to explore (with the policy's ensemble
/// `votes`, if it has one), and `lane_keep` for certain inside the envelope, whatever chose
/// before.
pub fn choose(
    settings: &DecisionSettings,
    context: &Context,
    greedy: Option<Action>,
    votes: Option<Votes>,
    explore: bool,
    draw: u64,
) -> (Choice, Option<Constraint>) {
    let choice = if explore {
        settings.exploration.choose(greedy, votes, draw)
    } else {
        Choice::greedy(greedy.unwrap_or(Action::LaneKeep))
    };
    match settings.envelope.check(context) {
        Some(limit) => (
            Choice {
                action: Action::LaneKeep,
                propensity: 1.0,
                explored: false,
                strategy: choice.strategy,
            },
            Some(limit),
        ),
        None => (choice, None),
    }
}

/// The decision path.
pub struct Decider {
    cache: Arc<PolicyCache>,
    store: Arc<dyn Store>,
    key: DecisionKey,
    nonces: Nonces,
    settings: DecisionSettings,
    /// The fleet-wide switch (`PUT /v1/exploration`): while off, `explore: true` is greedy.
    exploration_enabled: AtomicBool,
}

/// Distinct nonce counter values, handed to each thread in blocks: one shared counter taken
/// for every decision made its cache line travel between the request threads' cores.
struct Nonces {
    /// Tells this decider's blocks from another's in a thread's [`NONCE_BLOCK`] (tests run
    /// several servers in one process).
    id: u64,
    next_block: AtomicU64,
}

/// Counter values a thread takes at once.
const NONCES_PER_BLOCK: u64 = 256;

thread_local! {
    /// The thread's current block: whose (a [`Nonces::id`]), the next value, the block's end.
    static NONCE_BLOCK: std::cell::Cell<(u64, u64, u64)> = const { std::cell::Cell::new((0, 0, 0)) };
}

impl Nonces {
    fn new(seed: u64) -> Self {
        static IDS: AtomicU64 = AtomicU64::new(1);
        Self {
            id: IDS.fetch_add(1, Ordering::Relaxed),
            next_block: AtomicU64::new(seed),
        }
    }

    /// A counter value no other call on this decider returns (until 2⁶⁴ of them).
    fn take(&self) -> u64 {
        NONCE_BLOCK.with(|block| {
            let (id, next, end) = block.get();
            let (next, end) = if id == self.id && next != end {
                (next, end)
            } else {
                let start = self
                    .next_block
                    .fetch_add(NONCES_PER_BLOCK, Ordering::Relaxed);
                (start, start.wrapping_add(NONCES_PER_BLOCK))
            };
            block.set((self.id, next.wrapping_add(1), end));
            next
        })
    }
}

/// SplitMix64: turns the nonce counter into well-spread values.
fn mix(z: u64) -> u64 {
    use crate::learn::seeds::{GOLDEN, scramble};
    scramble(z.wrapping_add(GOLDEN))
}

impl Decider {
    /// A decider over the cache, falling back to the store while the cache is cold.
    pub fn new(
        cache: Arc<PolicyCache>,
        store: Arc<dyn Store>,
        key: DecisionKey,
        nonce_seed: u64,
        settings: DecisionSettings,
    ) -> Self {
        Self {
            cache,
            store,
            key,
            nonces: Nonces::new(nonce_seed),
            settings,
            exploration_enabled: AtomicBool::new(true),
        }
    }

    /// The decision path's settings.
    pub fn settings(&self) -> &DecisionSettings {
        &self.settings
    }

    /// Whether `explore: true` may explore.
    pub fn exploration_enabled(&self) -> bool {
        self.exploration_enabled.load(Ordering::Relaxed)
    }

    /// Follows the stored switch.
    pub fn set_exploration_enabled(&self, enabled: bool) {
        self.exploration_enabled.store(enabled, Ordering::Relaxed);
    }

    /// The key that checks decision ids.
    pub fn key(&self) -> &DecisionKey {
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
                if let Some(p) = &loaded {
                    self.cache.load(user, p.clone());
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
        let nonce = mix(self.nonces.take());
        let x = context.normalised();
        let evaluated = served
            .as_ref()
            .map(|(_, p)| p.policy.evaluate_normalised(&x));
        let scores: Option<Scores> = evaluated.map(|(_, s)| s);
        let greedy = evaluated.map(|(a, _)| a);
        let explore = explore && self.exploration_enabled();
        // Only a draw that will use them pays for the members' votes.
        let votes = match (&served, self.settings.exploration.strategy()) {
            (Some((_, p)), Strategy::Thompson) if explore => p.policy.votes_normalised(&x),
            _ => None,
        };
        // The draw is the nonce mixed once more: the id carries the nonce, not the draw.
        let (choice, constraint) =
            choose(&self.settings, &context, greedy, votes, explore, mix(nonce));
        let (source, model_version) = match &served {
            Some((source, p)) => (*source, Some(p.version)),
            None => (PolicySource::Default, None),
        };
        let claims = DecisionClaims {
            issued_ms: Timestamp::unix_ms_now(),
            nonce,
            context,
            action: choice.action,
            explored: choice.explored,
            propensity: choice.propensity,
            strategy: choice.strategy,
            constraint,
            source,
            model_version,
        };
        Ok(Decision {
            decision_id: self.key.issue(user, &claims),
            user_id: user.clone(),
            action: choice.action,
            scores: scores.map(|s| ScoresBody {
                lane_change: s.lane_change,
                lane_keep: s.lane_keep,
            }),
            propensity: choice.propensity,
            explored: choice.explored,
            strategy: choice.strategy,
            constrained: constraint.is_some(),
            constraint,
            policy: PolicyRef {
                source,
                model_version,
            },
        })
    }
}

#[cfg(test)]
mod tests;

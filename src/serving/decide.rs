//! Choosing an arm for a user in a context, and the decision id that records it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

use super::cache::{Lookup, PolicyCache};
use super::decision_id::{DecisionClaims, DecisionKey};
use crate::domain::action::Action;
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;
use crate::domain::timestamp::Timestamp;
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
    key: DecisionKey,
    nonces: Nonces,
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
        key: DecisionKey,
        nonce_seed: u64,
    ) -> Self {
        Self {
            cache,
            store,
            key,
            nonces: Nonces::new(nonce_seed),
        }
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
        let evaluated = served.as_ref().map(|(_, p)| p.policy.evaluate(&context));
        let scores: Option<Scores> = evaluated.map(|(_, s)| s);
        let policy_action = evaluated.map_or(Action::LaneKeep, |(a, _)| a);
        let action = if explore {
            explored_arm(nonce)
        } else {
            policy_action
        };
        let (source, model_version) = match &served {
            Some((source, p)) => (*source, Some(p.version)),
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

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    #[test]
    fn a_thread_keeps_two_deciders_apart_and_one_alone_takes_the_counter_in_order() {
        let a = Nonces::new(1000);
        let b = Nonces::new(5000);
        let (mut from_a, mut from_b) = (Vec::new(), Vec::new());
        for _ in 0..600 {
            from_a.push(a.take());
            from_b.push(b.take());
        }
        // Each decider's take replaces the thread's block, so here every take starts a block
        // of its own: wasteful (only tests run two servers), but never a value twice.
        for (name, values, seed) in [("a", &from_a, 1000), ("b", &from_b, 5000)] {
            let distinct: HashSet<_> = values.iter().collect();
            assert_eq!(distinct.len(), values.len(), "{name}");
            assert!(
                values.iter().all(|v| (v - seed) % NONCES_PER_BLOCK == 0),
                "{name}: each from a fresh block of its own counter"
            );
        }
        let alone = Nonces::new(7);
        let run: Vec<u64> = (0..600).map(|_| alone.take()).collect();
        assert_eq!(
            run,
            (7..607).collect::<Vec<_>>(),
            "one thread: the counter in order"
        );
    }

    #[test]
    fn threads_never_take_the_same_value() {
        let nonces = Arc::new(Nonces::new(u64::MAX - 1000));
        let taken: Vec<Vec<u64>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..4)
                .map(|_| {
                    let nonces = Arc::clone(&nonces);
                    scope.spawn(move || (0..5000).map(|_| nonces.take()).collect::<Vec<_>>())
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("no panic"))
                .collect()
        });
        let all: Vec<u64> = taken.into_iter().flatten().collect();
        let distinct: HashSet<_> = all.iter().collect();
        assert_eq!(
            distinct.len(),
            20_000,
            "the counter wrapped past u64::MAX too"
        );
    }
}

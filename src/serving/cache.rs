//! Published models in memory, kept current by the store's committed [`Change`]s.
//!
//! At start the cache is cold: a miss may read the user's model from the store, and a
//! background task loads every published model. Once warm, a miss means "no personal model".
//! Changes arrive in commit order, and a model only ever replaces an older version, so a
//! late load can never undo a publication; erasures during warm-up leave tombstones so a
//! late load cannot resurrect an erased user's model either.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasher, RandomState};
use std::sync::RwLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::domain::ids::UserId;
use crate::store::types::ServedPolicy;
use crate::store::{Change, ChangeSink};

/// What the cache knows about a user's personal model.
#[derive(Debug, Clone, Copy, PartialEq)]
#[expect(
    clippy::large_enum_variant,
    reason = "a short-lived copy out of the lock"
)]
pub enum Lookup {
    /// The published model.
    Hit(ServedPolicy),
    /// Known to have none.
    Absent,
    /// Not loaded yet: ask the store.
    Unknown,
}

/// Shards of the personal models: the two request threads of a small machine would
/// otherwise take turns on one lock's cache line for every decision.
const SHARDS: usize = 32;

type Shard = RwLock<HashMap<UserId, ServedPolicy>>;

/// The served models.
pub struct PolicyCache {
    shards: Box<[Shard]>,
    picker: RandomState,
    population: RwLock<Option<ServedPolicy>>,
    tombstones: RwLock<HashSet<UserId>>,
    warm: AtomicBool,
    generation: AtomicU64,
}

impl Default for PolicyCache {
    fn default() -> Self {
        Self {
            shards: (0..SHARDS).map(|_| Shard::default()).collect(),
            picker: RandomState::new(),
            population: RwLock::default(),
            tombstones: RwLock::default(),
            warm: AtomicBool::new(false),
            generation: AtomicU64::new(0),
        }
    }
}

fn newer(current: Option<&ServedPolicy>, candidate: &ServedPolicy) -> bool {
    current.is_none_or(|c| candidate.version > c.version)
}

impl PolicyCache {
    /// The user's personal model as far as memory knows.
    pub fn personal(&self, user: &str) -> Lookup {
        let users = self.shard(user).read().unwrap_or_else(|p| p.into_inner());
        match users.get(user) {
            Some(p) => Lookup::Hit(*p),
            None if self.warm.load(Ordering::Acquire) => Lookup::Absent,
            None => Lookup::Unknown,
        }
    }

    /// The population model, if one is published.
    pub fn population(&self) -> Option<ServedPolicy> {
        *self.population.read().unwrap_or_else(|p| p.into_inner())
    }

    /// Stores a model read from the store, unless a newer one or an erasure came first.
    pub fn load(&self, user: &UserId, policy: ServedPolicy) {
        let tombstoned = self
            .tombstones
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .contains(user);
        if tombstoned {
            return;
        }
        let mut users = self
            .shard(user.as_str())
            .write()
            .unwrap_or_else(|p| p.into_inner());
        if newer(users.get(user), &policy) {
            users.insert(user.clone(), policy);
        }
    }

    /// Stores the population model read from the store, unless a newer one came first.
    pub fn load_population(&self, policy: ServedPolicy) {
        let mut population = self.population.write().unwrap_or_else(|p| p.into_inner());
        if newer(population.as_ref(), &policy) {
            *population = Some(policy);
        }
    }

    /// Every published model is loaded: from now on a miss means "none".
    pub fn mark_warm(&self) {
        self.warm.store(true, Ordering::Release);
        self.tombstones
            .write()
            .unwrap_or_else(|p| p.into_inner())
            .clear();
    }

    /// Whether every published model is in memory.
    pub fn is_warm(&self) -> bool {
        self.warm.load(Ordering::Acquire)
    }

    /// Personal models in memory.
    pub fn len(&self) -> usize {
        self.shards
            .iter()
            .map(|s| s.read().unwrap_or_else(|p| p.into_inner()).len())
            .sum()
    }

    fn shard(&self, user: &str) -> &Shard {
        // The remainder is below SHARDS, so the cast back cannot truncate.
        &self.shards[(self.picker.hash_one(user) % SHARDS as u64) as usize]
    }

    /// Whether no personal model is in memory.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bumped by every change: lets derived caches (the evaluation matrix) notice staleness.
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }
}

impl ChangeSink for PolicyCache {
    fn apply(&self, change: &Change) {
        match change {
            Change::Published { user_id, policy } => {
                self.tombstones
                    .write()
                    .unwrap_or_else(|p| p.into_inner())
                    .remove(user_id);
                self.load(user_id, *policy);
            }
            Change::PopulationPublished(policy) => self.load_population(*policy),
            Change::Erased(user_id) => {
                if !self.is_warm() {
                    self.tombstones
                        .write()
                        .unwrap_or_else(|p| p.into_inner())
                        .insert(user_id.clone());
                }
                self.shard(user_id.as_str())
                    .write()
                    .unwrap_or_else(|p| p.into_inner())
                    .remove(user_id);
            }
            Change::DemonstrationsChanged(_) => {}
        }
        self.generation.fetch_add(1, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::network::Policy;

    fn served(version: i64) -> ServedPolicy {
        ServedPolicy {
            version,
            policy: Policy::from_slice(&[0.0; Policy::PARAMS]).unwrap(),
        }
    }

    #[test]
    fn an_older_load_never_replaces_a_newer_publication() {
        let cache = PolicyCache::default();
        let user = UserId::parse("u").unwrap();
        cache.apply(&Change::Published {
            user_id: user.clone(),
            policy: served(3),
        });
        cache.load(&user, served(2));
        assert_eq!(cache.personal("u"), Lookup::Hit(served(3)));
    }

    #[test]
    fn a_load_after_an_erasure_during_warm_up_is_ignored() {
        let cache = PolicyCache::default();
        let user = UserId::parse("u").unwrap();
        assert_eq!(cache.personal("u"), Lookup::Unknown);
        cache.apply(&Change::Erased(user.clone()));
        cache.load(&user, served(1));
        assert_eq!(cache.personal("u"), Lookup::Unknown);
        cache.mark_warm();
        assert_eq!(cache.personal("u"), Lookup::Absent);
    }
}

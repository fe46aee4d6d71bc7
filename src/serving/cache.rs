//! Published models in memory, kept current by the store's committed [`Change`]s.
//!
//! At start the cache is cold: a miss may read the user's model from the store, and a
//! background task loads every published model. Once warm, a miss means "no personal model".
//! Changes arrive in commit order, and a model only ever replaces an older version, so a
//! late load can never undo a publication; erasures during warm-up leave tombstones so a
//! late load cannot resurrect an erased user's model either.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasher, BuildHasherDefault, Hash, Hasher, RandomState};
use std::sync::RwLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use super::shared_priors::SharedPriors;
use super::test_set_changes::TestSetChanges;
use crate::domain::ids::UserId;
use crate::store::models::ServedPolicy;
use crate::store::{Change, ChangeSink};

/// What the cache knows about a user's personal model.
#[derive(Debug, Clone, PartialEq)]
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

/// A user id as the personal models are keyed: the SipHashes of it and of it with a tag,
/// under a key drawn at random for each process. The map holds no copy of the id, so a
/// lookup reads the table alone: with 100 000 users, following each entry's pointer to its
/// id's bytes was a cache miss on every decision. Two ids share a key with probability
/// about n² / 2¹²⁹ (10⁻²⁹ for 100 000 users), and without the process's keys no one can
/// choose ids that do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct UserKey {
    /// Picks the shard (bits 32–36) and the slot in it (the others).
    probe: u64,
    /// Tells apart ids whose `probe` is the same.
    check: u64,
}

impl Hash for UserKey {
    fn hash<H: Hasher>(&self, state: &mut H) {
        state.write_u64(self.probe);
    }
}

/// Hands a [`UserKey`]'s `probe`, already a keyed hash, to the map as it is.
#[derive(Default)]
struct ProbeHasher(u64);

impl Hasher for ProbeHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        // Only `write_u64` is used; anything else still hashes deterministically.
        for &b in bytes {
            self.0 = self.0.rotate_left(8) ^ u64::from(b);
        }
    }

    fn write_u64(&mut self, n: u64) {
        self.0 = n;
    }
}

/// Appended to the id for a [`UserKey`]'s `check`.
const CHECK_TAG: u8 = 0xC4;

type Shard = RwLock<HashMap<UserKey, ServedPolicy, BuildHasherDefault<ProbeHasher>>>;

/// The served models.
pub struct PolicyCache {
    shards: Box<[Shard]>,
    /// The key of a [`UserKey`]'s hashes.
    hasher: RandomState,
    population: RwLock<Option<ServedPolicy>>,
    tombstones: RwLock<HashSet<UserId>>,
    warm: AtomicBool,
    generation: AtomicU64,
    test_sets: TestSetChanges,
    priors: SharedPriors,
}

impl Default for PolicyCache {
    fn default() -> Self {
        Self {
            shards: (0..SHARDS).map(|_| Shard::default()).collect(),
            hasher: RandomState::new(),
            population: RwLock::default(),
            tombstones: RwLock::default(),
            warm: AtomicBool::new(false),
            generation: AtomicU64::new(0),
            test_sets: TestSetChanges::default(),
            priors: SharedPriors::default(),
        }
    }
}

fn newer(current: Option<&ServedPolicy>, candidate: &ServedPolicy) -> bool {
    current.is_none_or(|c| candidate.version > c.version)
}

impl PolicyCache {
    /// The user's personal model as far as memory knows.
    pub fn personal(&self, user: &str) -> Lookup {
        let key = self.key(user);
        let users = self.shard(key).read().unwrap_or_else(|p| p.into_inner());
        match users.get(&key) {
            Some(p) => Lookup::Hit(p.clone()),
            None if self.warm.load(Ordering::Acquire) => Lookup::Absent,
            None => Lookup::Unknown,
        }
    }

    /// The population model, if one is published.
    pub fn population(&self) -> Option<ServedPolicy> {
        self.population
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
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
        let key = self.key(user.as_str());
        let policy = self.priors.share(policy);
        let mut users = self.shard(key).write().unwrap_or_else(|p| p.into_inner());
        if newer(users.get(&key), &policy) {
            users.insert(key, policy);
        }
    }

    /// Stores the population model read from the store, unless a newer one came first.
    pub fn load_population(&self, policy: ServedPolicy) {
        let mut population = self.population.write().unwrap_or_else(|p| p.into_inner());
        if newer(population.as_ref(), &policy) {
            *population = Some(policy);
        }
    }

    /// Forgets every personal model but those of `users`: after a reload of every published
    /// model, what is not among them was erased.
    pub fn retain_users(&self, users: &[UserId]) {
        let keep: HashSet<UserKey> = users.iter().map(|u| self.key(u.as_str())).collect();
        for shard in &self.shards {
            shard
                .write()
                .unwrap_or_else(|p| p.into_inner())
                .retain(|key, _| keep.contains(key));
        }
        self.test_sets.record_all(self.generation());
        self.generation.fetch_add(1, Ordering::AcqRel);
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

    fn key(&self, user: &str) -> UserKey {
        // Two inputs under one key, not one input under two: `RandomState::new` derives the
        // keys of a thread's successive states from each other.
        UserKey {
            probe: self.hasher.hash_one(user),
            check: self.hasher.hash_one((user, CHECK_TAG)),
        }
    }

    /// Bits the map's own slot choice (the low bits) and tag (the top 7) do not use, so
    /// the keys within one shard still spread over all its slots.
    fn shard(&self, key: UserKey) -> &Shard {
        // The remainder is below SHARDS, so the cast back cannot truncate.
        &self.shards[((key.probe >> 32) % SHARDS as u64) as usize]
    }

    /// Whether no personal model is in memory.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bumped by every change: lets derived caches (the evaluation matrix) notice staleness.
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }

    /// The users whose demonstrations may have changed since `generation`, or `None` when
    /// that is not known: the evaluation reads again only their test sets.
    pub fn test_sets_changed_since(&self, generation: u64) -> Option<HashSet<UserId>> {
        self.test_sets.since(generation)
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
                self.load(user_id, policy.clone());
            }
            Change::PopulationPublished(policy) => self.load_population(policy.clone()),
            Change::Erased(user_id) => {
                self.test_sets.record(self.generation(), user_id);
                if !self.is_warm() {
                    self.tombstones
                        .write()
                        .unwrap_or_else(|p| p.into_inner())
                        .insert(user_id.clone());
                }
                let key = self.key(user_id.as_str());
                self.shard(key)
                    .write()
                    .unwrap_or_else(|p| p.into_inner())
                    .remove(&key);
            }
            Change::DemonstrationsChanged(user_id) => {
                self.test_sets.record(self.generation(), user_id);
            }
        }
        self.generation.fetch_add(1, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::model::Model;
    use crate::learn::network::Policy;

    fn served(version: i64) -> ServedPolicy {
        ServedPolicy {
            version,
            policy: Model::paper(Policy::from_slice(&[0.0; Policy::PARAMS]).unwrap()),
        }
    }

    #[test]
    fn retaining_users_forgets_every_other_model() {
        let cache = PolicyCache::default();
        let users: Vec<UserId> = ["a", "b", "c"].map(|u| UserId::parse(u).unwrap()).into();
        for u in &users {
            cache.load(u, served(1));
        }
        cache.retain_users(&users[1..2]);
        assert_eq!(cache.len(), 1);
        assert_eq!(cache.personal("b"), Lookup::Hit(served(1)));
        assert_ne!(cache.personal("a"), Lookup::Hit(served(1)));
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
    fn each_user_has_its_own_model_and_an_erasure_removes_only_its_own() {
        let cache = PolicyCache::default();
        let users: Vec<UserId> = (0..2000)
            .map(|i| UserId::parse(&format!("user-{i}")).unwrap())
            .collect();
        for (i, user) in users.iter().enumerate() {
            cache.load(user, served(i as i64 + 1));
        }
        cache.mark_warm();
        assert_eq!(cache.len(), users.len());
        cache.apply(&Change::Erased(users[7].clone()));
        assert_eq!(cache.personal("user-7"), Lookup::Absent);
        assert_eq!(cache.personal("user-70"), Lookup::Hit(served(71)));
        assert_eq!(cache.personal("user-1999"), Lookup::Hit(served(2000)));
        assert_eq!(cache.personal("user-2000"), Lookup::Absent);
        assert_eq!(cache.len(), users.len() - 1);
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

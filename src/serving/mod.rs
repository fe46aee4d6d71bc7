//! The decision path: the served policies in memory, decision ids, choosing an arm by the
//! exploration strategy, and the safety envelope no decision crosses.
//!
//! Nothing here waits on training, and once the cache is warm nothing waits on the disk.

pub mod cache;
pub mod decide;
pub mod decision_id;
pub mod envelope;
pub mod exploration;
pub mod follow;
pub mod shared_priors;
pub mod test_set_changes;

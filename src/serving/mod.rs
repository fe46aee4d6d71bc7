//! The decision path: the served policies in memory, decision ids, and choosing an arm.
//!
//! Nothing here waits on training, and once the cache is warm nothing waits on the disk.

pub mod cache;
pub mod decide;
pub mod decision_id;

//! The fleet-wide exploration switch: one stored flag an admin sets and every process polls,
//! so exploration can be stopped for the whole fleet at runtime.

use async_trait::async_trait;

use super::StoreError;

/// Keeping the exploration switch.
#[async_trait]
pub trait ExplorationSwitch: Send + Sync {
    /// Whether `explore: true` may explore (true until an admin switches it off).
    async fn exploration_enabled(&self) -> Result<bool, StoreError>;
    /// Switches exploration on or off for every process, durably.
    async fn set_exploration_enabled(&self, enabled: bool) -> Result<(), StoreError>;
}

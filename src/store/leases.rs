//! Leases: which worker retrains a user, or the population model, now. Several workers on
//! one database each schedule every waiting user (they all read the feedback log); before a
//! retrain a worker claims the user's lease, renews it while it trains, and records the
//! gate run only under the generation it claimed, so two workers never train a user at once
//! and one whose lease ran out (stalled, or cut off) can never overwrite a newer model.
//! Expiry is on the database's clock, which every worker shares.

use std::time::Duration;

use async_trait::async_trait;

use super::StoreError;
use super::feedback::RetrainJob;

/// Claiming, renewing and ending leases.
#[async_trait]
pub trait Leases: Send + Sync {
    /// Claims the retrain of `job`'s user for `owner` for `lease`, without waiting for
    /// another claim in progress.
    async fn claim_retrain(
        &self,
        job: &RetrainJob,
        owner: &str,
        lease: Duration,
    ) -> Result<RetrainClaim, StoreError>;
    /// Extends a held lease by `lease` from now; `false` when it is no longer held.
    async fn renew_retrain(
        &self,
        job: &RetrainJob,
        held: &Lease,
        lease: Duration,
    ) -> Result<bool, StoreError>;
    /// Ends a held lease (the gate run is recorded, or failed), so another worker can take
    /// the user at once.
    async fn release_retrain(&self, job: &RetrainJob, held: &Lease) -> Result<(), StoreError>;
    /// Claims the population model's training for `owner`; `None` while another holds it.
    async fn claim_population(
        &self,
        owner: &str,
        lease: Duration,
    ) -> Result<Option<Lease>, StoreError>;
    /// Extends the population lease; `false` when it is no longer held.
    async fn renew_population(&self, held: &Lease, lease: Duration) -> Result<bool, StoreError>;
    /// Ends the population lease.
    async fn release_population(&self, held: &Lease) -> Result<(), StoreError>;
}

/// A held lease: who holds it and the generation its claim moved the lease to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    /// The holder, one id per worker process.
    pub owner: String,
    /// Moved on by every claim; a record under an older one is refused.
    pub generation: i64,
}

/// What claiming a user's retrain found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RetrainClaim {
    /// This worker holds the lease now.
    Claimed(Lease),
    /// Another worker holds it until this time (ms, the database's clock): try again then.
    Held {
        /// When the lease runs out unless renewed.
        until_ms: i64,
    },
    /// Another worker's gate run already covered the job's events: nothing to do.
    Trained,
    /// The user was erased, or erased and re-created, since the job was scheduled.
    Gone,
}

/// A lease in milliseconds, as the databases store expiry.
pub fn lease_ms(lease: Duration) -> i64 {
    i64::try_from(lease.as_millis()).unwrap_or(i64::MAX)
}

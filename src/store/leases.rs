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

/// Implements [`Leases`] for a store whose module defines the write jobs `ClaimRetrain`,
/// `Touch` (renew with a duration, release without) and `ClaimPopulation` in its engine's
/// SQL, and a `write` method that runs a job in a transaction: the trait's methods are the
/// same glue on either engine.
macro_rules! leases_by_write_jobs {
    ($store:ty) => {
        #[async_trait::async_trait]
        impl $crate::store::leases::Leases for $store {
            async fn claim_retrain(
                &self,
                job: &$crate::store::feedback::RetrainJob,
                owner: &str,
                lease: std::time::Duration,
            ) -> Result<$crate::store::leases::RetrainClaim, $crate::store::StoreError> {
                self.write(ClaimRetrain {
                    job: job.clone(),
                    owner: owner.to_string(),
                    lease_ms: $crate::store::leases::lease_ms(lease),
                })
                .await
            }

            async fn renew_retrain(
                &self,
                job: &$crate::store::feedback::RetrainJob,
                held: &$crate::store::leases::Lease,
                lease: std::time::Duration,
            ) -> Result<bool, $crate::store::StoreError> {
                self.write(Touch {
                    user: Some(job.user_id.to_string()),
                    held: held.clone(),
                    lease_ms: Some($crate::store::leases::lease_ms(lease)),
                })
                .await
            }

            async fn release_retrain(
                &self,
                job: &$crate::store::feedback::RetrainJob,
                held: &$crate::store::leases::Lease,
            ) -> Result<(), $crate::store::StoreError> {
                self.write(Touch {
                    user: Some(job.user_id.to_string()),
                    held: held.clone(),
                    lease_ms: None,
                })
                .await
                .map(|_| ())
            }

            async fn claim_population(
                &self,
                owner: &str,
                lease: std::time::Duration,
            ) -> Result<Option<$crate::store::leases::Lease>, $crate::store::StoreError> {
                self.write(ClaimPopulation {
                    owner: owner.to_string(),
                    lease_ms: $crate::store::leases::lease_ms(lease),
                })
                .await
            }

            async fn renew_population(
                &self,
                held: &$crate::store::leases::Lease,
                lease: std::time::Duration,
            ) -> Result<bool, $crate::store::StoreError> {
                self.write(Touch {
                    user: None,
                    held: held.clone(),
                    lease_ms: Some($crate::store::leases::lease_ms(lease)),
                })
                .await
            }

            async fn release_population(
                &self,
                held: &$crate::store::leases::Lease,
            ) -> Result<(), $crate::store::StoreError> {
                self.write(Touch {
                    user: None,
                    held: held.clone(),
                    lease_ms: None,
                })
                .await
                .map(|_| ())
            }
        }
    };
}
pub(crate) use leases_by_write_jobs;

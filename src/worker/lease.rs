//! Holding a lease while work runs: the work's future beside a renewal every third of the
//! lease, so a long training keeps its claim and a worker that dies loses it within a lease.

use std::future::Future;
use std::time::Duration;

use crate::store::StoreError;

/// Runs `work` to its end, calling `renew` every third of `lease` meanwhile. A renewal that
/// fails or finds the lease gone is logged; the work goes on, and its record is refused if
/// another worker claimed the lease since (the record checks the generation).
pub async fn renewed<T, R>(
    lease: Duration,
    what: &str,
    mut renew: impl FnMut() -> R,
    work: impl Future<Output = T>,
) -> T
where
    R: Future<Output = Result<bool, StoreError>>,
{
    tokio::pin!(work);
    let every = (lease / 3).max(Duration::from_millis(100));
    let mut next = tokio::time::Instant::now() + every;
    loop {
        tokio::select! {
            done = &mut work => return done,
            () = tokio::time::sleep_until(next) => {
                next += every;
                match renew().await {
                    Ok(true) => {}
                    Ok(false) => tracing::warn!(what, "lease lost while working; its record will be refused"),
                    Err(e) => tracing::warn!(what, error = %e.chain(), "cannot renew a lease"),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};

    use super::*;

    #[tokio::test(start_paused = true)]
    async fn the_lease_is_renewed_every_third_while_the_work_runs_and_not_after() {
        let renewals = Arc::new(AtomicU32::new(0));
        let counted = Arc::clone(&renewals);
        let out = renewed(
            Duration::from_secs(3),
            "test",
            move || {
                let counted = Arc::clone(&counted);
                async move {
                    counted.fetch_add(1, Ordering::SeqCst);
                    Ok(true)
                }
            },
            async {
                tokio::time::sleep(Duration::from_millis(3_500)).await;
                7
            },
        )
        .await;
        assert_eq!(out, 7);
        assert_eq!(renewals.load(Ordering::SeqCst), 3, "at 1 s, 2 s and 3 s");
        tokio::time::sleep(Duration::from_secs(5)).await;
        assert_eq!(renewals.load(Ordering::SeqCst), 3);
    }
}

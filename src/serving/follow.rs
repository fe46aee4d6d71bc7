//! Following the changes other processes commit: every API process polls the store's change
//! log (`--poll-interval-ms`, sooner when the store hints that something changed) and brings
//! its policy cache up to date, so a model published by a worker elsewhere is served here
//! within about a poll. A logged change names what changed; the current state is read from
//! the store, so applying a change twice, or this process's own changes again, is harmless.

use std::sync::Arc;
use std::time::Duration;

use tokio_util::sync::CancellationToken;

use super::cache::{Lookup, PolicyCache};
use crate::store::changes::{ChangeKind, ChangeRead, LoggedChange};
use crate::store::{Change, ChangeSink, Store, StoreError};

/// Most changes read at once.
const READ_LIMIT: u32 = 1000;

/// Where the follower is in the change log.
pub struct Follower {
    store: Arc<dyn Store>,
    cache: Arc<PolicyCache>,
    /// Every change up to this seq is applied.
    applied: i64,
}

impl Follower {
    /// A follower that applies the changes logged from now on: start it before the cache
    /// is warmed, which loads what was published before.
    pub async fn start(store: Arc<dyn Store>, cache: Arc<PolicyCache>) -> Result<Self, StoreError> {
        let applied = store.changes_since(i64::MAX, 1).await?.newest;
        Ok(Self {
            store,
            cache,
            applied,
        })
    }

    /// Polls until `shutdown`, every `interval` or at the store's hint.
    pub async fn run(mut self, interval: Duration, shutdown: CancellationToken) {
        loop {
            if let Err(e) = self.catch_up().await {
                tracing::warn!(error = %e.chain(), "could not follow the change log; serving from memory");
            }
            tokio::select! {
                () = shutdown.cancelled() => return,
                () = self.store.wait_for_changes(interval) => {}
            }
        }
    }

    /// Applies every change logged since the last one applied. Returns how many.
    pub async fn catch_up(&mut self) -> Result<usize, StoreError> {
        let mut applied = 0;
        loop {
            let read = self.store.changes_since(self.applied, READ_LIMIT).await?;
            if missed(self.applied, &read) {
                tracing::warn!(
                    applied = self.applied,
                    oldest = read.oldest,
                    "fell behind the change log; reloading every model"
                );
                self.reload(read.newest).await?;
                continue;
            }
            let Some(last) = read.changes.last().map(|c| c.seq) else {
                return Ok(applied);
            };
            for change in &read.changes {
                self.apply(change).await?;
            }
            applied += read.changes.len();
            self.applied = last;
        }
    }

    async fn apply(&self, change: &LoggedChange) -> Result<(), StoreError> {
        match &change.kind {
            ChangeKind::Published { user_id, version } => {
                if let Lookup::Hit(served) = self.cache.personal(user_id.as_str())
                    && served.version >= *version
                {
                    return Ok(());
                }
                if let Some(policy) = self.store.active_policy(user_id).await? {
                    self.cache.apply(&Change::Published {
                        user_id: user_id.clone(),
                        policy,
                    });
                }
            }
            ChangeKind::Population { version } => {
                let current = self.cache.population().map(|p| p.version);
                if current.is_none_or(|v| v < *version)
                    && let Some(p) = self.store.published_population().await?
                {
                    self.cache.load_population(p);
                }
            }
            ChangeKind::Erased(user_id) => self.cache.apply(&Change::Erased(user_id.clone())),
            ChangeKind::Demonstrations(user_id) => self
                .cache
                .apply(&Change::DemonstrationsChanged(user_id.clone())),
        }
        Ok(())
    }

    /// Reloads every published model, forgets the others, and follows on from `newest`.
    async fn reload(&mut self, newest: i64) -> Result<(), StoreError> {
        const PAGE: u32 = 2000;
        let mut users = Vec::new();
        let mut after = None;
        loop {
            let page = self.store.active_policies(after.as_ref(), PAGE).await?;
            let full = page.len() == PAGE as usize;
            after = page.last().map(|(u, _)| u.clone());
            for (user, policy) in page {
                self.cache.load(&user, policy);
                users.push(user);
            }
            if !full {
                break;
            }
        }
        self.cache.retain_users(&users);
        if let Some(p) = self.store.published_population().await? {
            self.cache.load_population(p);
        }
        self.applied = newest;
        Ok(())
    }
}

/// Whether changes after `applied` were deleted before they were read.
fn missed(applied: i64, read: &ChangeRead) -> bool {
    read.newest > applied && (read.oldest == 0 || read.oldest > applied.saturating_add(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(oldest: i64, newest: i64) -> ChangeRead {
        ChangeRead {
            changes: Vec::new(),
            newest,
            oldest,
        }
    }

    #[test]
    fn a_gap_before_the_oldest_kept_change_is_missed() {
        assert!(!missed(0, &read(0, 0)), "an empty log");
        assert!(!missed(4, &read(5, 9)), "the next change is kept");
        assert!(!missed(9, &read(7, 9)), "nothing new");
        assert!(missed(4, &read(6, 9)), "change 5 was deleted unread");
        assert!(
            !missed(9, &read(0, 9)),
            "every change was deleted, none unread"
        );
        assert!(
            missed(4, &read(0, 9)),
            "every change was deleted, five unread"
        );
    }
}

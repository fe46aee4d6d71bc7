//! The fleet's aggregates in SQLite: four grouped scans, in one read transaction.

use async_trait::async_trait;

use super::SqliteStore;
use crate::store::StoreError;
use crate::store::error::During;
use crate::store::fleet::{Fleet, FleetSummary, Tally};

#[async_trait]
impl Fleet for SqliteStore {
    async fn fleet_summary(&self, bins: u32) -> Result<FleetSummary, StoreError> {
        const READING: &str = "reading the fleet's figures";
        let mut tx = self.pool.begin().await.during(READING)?;
        let mut tally = Tally::new(bins);
        let statuses = sqlx::query(
            "SELECT CASE WHEN s.active_version IS NOT NULL THEN 2
                         WHEN s.verdict = 'gated' THEN 1 ELSE 0 END AS status, COUNT(*) AS n
             FROM users u LEFT JOIN user_state s USING (user_id) GROUP BY status",
        )
        .fetch_all(&mut *tx)
        .await
        .during(READING)?;
        tally.statuses(&statuses)?;
        let steps = sqlx::query(
            "SELECT verdict, step, COUNT(*) AS n FROM user_state
             WHERE verdict IS NOT NULL AND step IS NOT NULL GROUP BY verdict, step",
        )
        .fetch_all(&mut *tx)
        .await
        .during(READING)?;
        tally.steps(&steps)?;
        // fleet::bin_of in SQL: the same product, truncated (it is not negative).
        let histograms = sqlx::query(
            "SELECT 0 AS accuracy, MIN(CAST(consistency_ratio * ?1 AS INTEGER), ?1 - 1) AS bin,
                    COUNT(*) AS n
             FROM user_state WHERE consistency_ratio IS NOT NULL GROUP BY bin
             UNION ALL
             SELECT 1, MIN(CAST(active_accuracy * ?1 AS INTEGER), ?1 - 1) AS bin, COUNT(*)
             FROM user_state WHERE active_version IS NOT NULL AND active_accuracy IS NOT NULL
             GROUP BY bin",
        )
        .bind(i64::from(bins.max(1)))
        .fetch_all(&mut *tx)
        .await
        .during(READING)?;
        tally.bins(&histograms)?;
        tx.commit().await.during(READING)?;
        Ok(tally.done())
    }
}

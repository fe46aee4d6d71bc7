//! The exploration switch in SQLite: the `exploration_enabled` flag in `meta`.

use async_trait::async_trait;
use sqlx::{Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::store::StoreError;
use crate::store::error::During;
use crate::store::exploration::ExplorationSwitch;

struct SetExploration(bool);

#[async_trait]
impl WriteJob for SetExploration {
    type Output = ();
    const OPERATION: &'static str = "switching exploration";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<()>, StoreError> {
        sqlx::query("UPDATE meta SET value = ? WHERE key = 'exploration_enabled'")
            .bind(i64::from(self.0))
            .execute(conn)
            .await?;
        Ok(((), Vec::new()))
    }
}

#[async_trait]
impl ExplorationSwitch for SqliteStore {
    async fn exploration_enabled(&self) -> Result<bool, StoreError> {
        const READING: &str = "reading the exploration switch";
        let mut conn = self.pool.acquire().await.during(READING)?;
        let row = sqlx::query("SELECT value FROM meta WHERE key = 'exploration_enabled'")
            .fetch_one(&mut *conn)
            .await
            .during(READING)?;
        let value: i64 = row.try_get("value").during(READING)?;
        Ok(value != 0)
    }

    async fn set_exploration_enabled(&self, enabled: bool) -> Result<(), StoreError> {
        self.write(SetExploration(enabled)).await
    }
}

//! The exploration switch in PostgreSQL: the `exploration_enabled` flag in `meta`, 1 or 0
//! as on SQLite, so both schemas keep their counters in one integer table.

use async_trait::async_trait;
use sqlx::PgConnection;

use super::{Applied, PostgresStore, WriteJob};
use crate::store::StoreError;
use crate::store::error::During;
use crate::store::exploration::ExplorationSwitch;

/// Switches exploration on (`true`) or off.
struct SetExploration(bool);

#[async_trait]
impl WriteJob for SetExploration {
    type Output = ();
    const OPERATION: &'static str = "switching exploration";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<()>, StoreError> {
        sqlx::query("UPDATE meta SET value = $1 WHERE key = 'exploration_enabled'")
            .bind(i64::from(self.0))
            .execute(conn)
            .await?;
        Ok(((), Vec::new()))
    }
}

#[async_trait]
impl ExplorationSwitch for PostgresStore {
    async fn exploration_enabled(&self) -> Result<bool, StoreError> {
        let value: i64 =
            sqlx::query_scalar("SELECT value FROM meta WHERE key = 'exploration_enabled'")
                .fetch_one(&self.pool)
                .await
                .during("reading the exploration switch")?;
        Ok(value != 0)
    }

    async fn set_exploration_enabled(&self, enabled: bool) -> Result<(), StoreError> {
        self.write(SetExploration(enabled)).await
    }
}

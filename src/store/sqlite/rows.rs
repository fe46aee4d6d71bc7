//! Decoding stored rows into domain values. A row that fails to decode is reported as
//! [`StoreError::Corrupt`], never a panic.

use sqlx::Row;
use sqlx::sqlite::SqliteRow;

use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::learn::gate::Verdict;
use crate::learn::model::Model;
use crate::learn::trainer::TrainingReport;
use crate::store::StoreError;
use crate::store::models::{GateState, VersionRow};

fn corrupt(what: impl std::fmt::Display) -> StoreError {
    StoreError::corrupt(what)
}

pub fn context(row: &SqliteRow) -> Result<Context, StoreError> {
    let values = [
        row.try_get("front_gap_m")?,
        row.try_get("rear_gap_m")?,
        row.try_get("rear_speed_kph")?,
    ];
    Context::new(values).map_err(|e| corrupt(format!("stored context {values:?}: {e:?}")))
}

pub fn action(row: &SqliteRow) -> Result<Action, StoreError> {
    let text: String = row.try_get("action")?;
    Action::parse(&text).ok_or_else(|| corrupt(format!("stored action {text:?}")))
}

pub fn reward(row: &SqliteRow) -> Result<Reward, StoreError> {
    let value: i64 = row.try_get("reward")?;
    Reward::from_i64(value).ok_or_else(|| corrupt(format!("stored reward {value}")))
}

/// The user id in `column` (a name or an index).
pub fn user_id<I: sqlx::ColumnIndex<SqliteRow>>(
    row: &SqliteRow,
    column: I,
) -> Result<UserId, StoreError> {
    let text: String = row.try_get(column)?;
    UserId::parse_stored(&text).map_err(corrupt)
}

pub fn timestamp(row: &SqliteRow, column: &str) -> Result<Timestamp, StoreError> {
    let text: String = row.try_get(column)?;
    Timestamp::parse(&text).map_err(corrupt)
}

pub fn verdict(text: &str) -> Result<Verdict, StoreError> {
    serde_json::from_value(serde_json::Value::String(text.to_string()))
        .map_err(|_| corrupt(format!("stored verdict {text:?}")))
}

pub fn verdict_name(v: Verdict) -> &'static str {
    match v {
        Verdict::Collecting => "collecting",
        Verdict::Gated => "gated",
        Verdict::Passed => "passed",
    }
}

pub fn json<T: serde::de::DeserializeOwned>(
    row: &SqliteRow,
    column: &str,
) -> Result<T, StoreError> {
    let text: String = row.try_get(column)?;
    serde_json::from_str(&text).map_err(|e| corrupt(format!("stored {column}: {e}")))
}

pub fn to_json<T: serde::Serialize>(value: &T) -> String {
    // Serialising our own plain data types to JSON cannot fail.
    serde_json::to_string(value).unwrap_or_else(|_| "null".to_string())
}

pub fn policy(row: &SqliteRow) -> Result<Model, StoreError> {
    json(row, "policy")
}

pub fn version(row: &SqliteRow) -> Result<VersionRow, StoreError> {
    let verdict_text: String = row.try_get("verdict")?;
    Ok(VersionRow {
        version: row.try_get("version")?,
        trained_at: timestamp(row, "trained_at")?,
        published: row.try_get::<i64, _>("published")? == 1,
        verdict: verdict(&verdict_text)?,
        reasons: json(row, "reasons")?,
        feedback_events: row.try_get("feedback_events")?,
        consistency_ratio: row.try_get("consistency_ratio")?,
        policy: policy(row)?,
        report: json::<TrainingReport>(row, "report")?,
    })
}

/// The gate columns of `user_state`, absent before the first gate run.
pub fn gate_state(row: &SqliteRow) -> Result<Option<GateState>, StoreError> {
    let Some(verdict_text) = row.try_get::<Option<String>, _>("verdict")? else {
        return Ok(None);
    };
    let reasons: Option<String> = row.try_get("reasons")?;
    let evaluated: Option<String> = row.try_get("evaluated_at")?;
    Ok(Some(GateState {
        verdict: verdict(&verdict_text)?,
        reasons: serde_json::from_str(reasons.as_deref().unwrap_or("[]")).map_err(corrupt)?,
        consistency_ratio: row.try_get("consistency_ratio")?,
        span: row
            .try_get::<Option<String>, _>("span")?
            .map(|text| serde_json::from_str(&text).map_err(corrupt))
            .transpose()?,
        evaluated_at: Timestamp::parse(evaluated.as_deref().unwrap_or("")).map_err(corrupt)?,
    }))
}

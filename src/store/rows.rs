//! Decoding stored rows into domain values, for both stores: each store's row type reads its
//! columns through [`Columns`], and the decoding above it is shared. A row that fails to
//! decode is reported as [`StoreError::Corrupt`], never a panic.

use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::learn::gate::{GateStep, Verdict};
use crate::learn::model::Model;
use crate::learn::trainer::TrainingReport;
use crate::learn::{Demonstration, Feedback};
use crate::store::StoreError;
use crate::store::feedback::{PublishedModel, StoredFeedback, TrainingData};
use crate::store::models::{GateRun, GateState, VersionRow};
use crate::store::population::PopulationVersion;
use crate::store::tokens::TokenRecord;
use crate::store::users::UserSummaryRow;

/// A stored row's columns by name, in the types both schemas store them as: integers are
/// 64-bit, reals double, timestamps and JSON text, flags 0/1 on SQLite and booleans on
/// PostgreSQL.
pub trait Columns {
    /// A text column.
    fn text(&self, column: &str) -> Result<String, StoreError>;
    /// A nullable text column.
    fn text_or_null(&self, column: &str) -> Result<Option<String>, StoreError>;
    /// An integer column.
    fn int(&self, column: &str) -> Result<i64, StoreError>;
    /// A nullable integer column.
    fn int_or_null(&self, column: &str) -> Result<Option<i64>, StoreError>;
    /// A real column.
    fn real(&self, column: &str) -> Result<f64, StoreError>;
    /// A nullable real column.
    fn real_or_null(&self, column: &str) -> Result<Option<f64>, StoreError>;
    /// A blob column.
    fn bytes(&self, column: &str) -> Result<Vec<u8>, StoreError>;
    /// A flag column.
    fn flag(&self, column: &str) -> Result<bool, StoreError>;
}

/// Implements [`Columns`] for a sqlx row type through `try_get`; `$flag` decodes a flag.
macro_rules! columns_by_try_get {
    ($row:ty, |$r:ident, $c:ident| $flag:expr) => {
        impl $crate::store::rows::Columns for $row {
            fn text(&self, column: &str) -> Result<String, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn text_or_null(
                &self,
                column: &str,
            ) -> Result<Option<String>, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn int(&self, column: &str) -> Result<i64, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn int_or_null(&self, column: &str) -> Result<Option<i64>, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn real(&self, column: &str) -> Result<f64, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn real_or_null(&self, column: &str) -> Result<Option<f64>, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn bytes(&self, column: &str) -> Result<Vec<u8>, $crate::store::StoreError> {
                Ok(sqlx::Row::try_get(self, column)?)
            }
            fn flag(&self, column: &str) -> Result<bool, $crate::store::StoreError> {
                let ($r, $c) = (self, column);
                $flag
            }
        }
    };
}

columns_by_try_get!(sqlx::sqlite::SqliteRow, |row, column| Ok(
    sqlx::Row::try_get::<i64, _>(row, column)? == 1
));
columns_by_try_get!(sqlx::postgres::PgRow, |row, column| Ok(sqlx::Row::try_get(
    row, column
)?));

fn corrupt(what: impl std::fmt::Display) -> StoreError {
    StoreError::corrupt(what)
}

pub fn context(row: &impl Columns) -> Result<Context, StoreError> {
    let values = [
        row.real("front_gap_m")?,
        row.real("rear_gap_m")?,
        row.real("rear_speed_kph")?,
    ];
    Context::new(values).map_err(|e| corrupt(format!("stored context {values:?}: {e:?}")))
}

pub fn action(row: &impl Columns) -> Result<Action, StoreError> {
    let text = row.text("action")?;
    Action::parse(&text).ok_or_else(|| corrupt(format!("stored action {text:?}")))
}

pub fn reward(row: &impl Columns) -> Result<Reward, StoreError> {
    let value = row.int("reward")?;
    Reward::from_i64(value).ok_or_else(|| corrupt(format!("stored reward {value}")))
}

/// The user id in `column`.
pub fn user_id(row: &impl Columns, column: &str) -> Result<UserId, StoreError> {
    UserId::parse_stored(&row.text(column)?).map_err(corrupt)
}

pub fn timestamp(row: &impl Columns, column: &str) -> Result<Timestamp, StoreError> {
    Timestamp::parse(&row.text(column)?).map_err(corrupt)
}

pub fn verdict(text: &str) -> Result<Verdict, StoreError> {
    serde_json::from_value(serde_json::Value::String(text.to_string()))
        .map_err(|_| corrupt(format!("stored verdict {text:?}")))
}

pub fn step(text: &str) -> Result<GateStep, StoreError> {
    GateStep::parse(text).ok_or_else(|| corrupt(format!("stored gate step {text:?}")))
}

/// The columns [`gate_run`] decodes, for both stores' queries.
pub const GATE_RUN_COLUMNS: &str = "run, evaluated_at, verdict, step, reasons, feedback_events, \
     consistency_ratio, span, train_accuracy, validation_accuracy, version, published";

/// A row of `gate_verdicts`.
pub fn gate_run(row: &impl Columns) -> Result<GateRun, StoreError> {
    Ok(GateRun {
        run: row.int("run")?,
        evaluated_at: timestamp(row, "evaluated_at")?,
        verdict: verdict(&row.text("verdict")?)?,
        step: step(&row.text("step")?)?,
        reasons: json(row, "reasons")?,
        feedback_events: row.int("feedback_events")?,
        consistency_ratio: row.real_or_null("consistency_ratio")?,
        span: row
            .text_or_null("span")?
            .map(|text| serde_json::from_str(&text).map_err(corrupt))
            .transpose()?,
        train_accuracy: row.real_or_null("train_accuracy")?,
        validation_accuracy: row.real_or_null("validation_accuracy")?,
        version: row.int_or_null("version")?,
        published: row.flag("published")?,
    })
}

pub fn verdict_name(v: Verdict) -> &'static str {
    match v {
        Verdict::Collecting => "collecting",
        Verdict::Gated => "gated",
        Verdict::Passed => "passed",
    }
}

pub fn json<T: serde::de::DeserializeOwned>(
    row: &impl Columns,
    column: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(&row.text(column)?).map_err(|e| corrupt(format!("stored {column}: {e}")))
}

pub fn to_json<T: serde::Serialize>(value: &T) -> String {
    // Serialising our own plain data types to JSON cannot fail.
    serde_json::to_string(value).unwrap_or_else(|_| "null".to_string())
}

pub fn policy(row: &impl Columns) -> Result<Model, StoreError> {
    json(row, "policy")
}

pub fn version(row: &impl Columns) -> Result<VersionRow, StoreError> {
    Ok(VersionRow {
        version: row.int("version")?,
        trained_at: timestamp(row, "trained_at")?,
        published: row.flag("published")?,
        verdict: verdict(&row.text("verdict")?)?,
        reasons: json(row, "reasons")?,
        feedback_events: row.int("feedback_events")?,
        consistency_ratio: row.real_or_null("consistency_ratio")?,
        policy: policy(row)?,
        report: json::<TrainingReport>(row, "report")?,
    })
}

/// The gate columns of `user_state`, absent before the first gate run.
pub fn gate_state(row: &impl Columns) -> Result<Option<GateState>, StoreError> {
    let Some(verdict_text) = row.text_or_null("verdict")? else {
        return Ok(None);
    };
    let reasons = row.text_or_null("reasons")?;
    let evaluated = row.text_or_null("evaluated_at")?;
    Ok(Some(GateState {
        verdict: verdict(&verdict_text)?,
        reasons: serde_json::from_str(reasons.as_deref().unwrap_or("[]")).map_err(corrupt)?,
        consistency_ratio: row.real_or_null("consistency_ratio")?,
        span: row
            .text_or_null("span")?
            .map(|text| serde_json::from_str(&text).map_err(corrupt))
            .transpose()?,
        evaluated_at: Timestamp::parse(evaluated.as_deref().unwrap_or("")).map_err(corrupt)?,
    }))
}

/// The columns [`stored_feedback`] decodes.
pub const STORED_FEEDBACK_COLUMNS: &str = "event_id, user_id, decision_id, front_gap_m, \
     rear_gap_m, rear_speed_kph, action, reward, propensity, policy_source, model_version, \
     occurred_at, received_at";

/// A stored feedback row as the API returns it.
pub fn stored_feedback(row: &impl Columns) -> Result<StoredFeedback, StoreError> {
    Ok(StoredFeedback {
        event_id: row.text("event_id")?,
        user_id: row.text("user_id")?,
        decision_id: row.text_or_null("decision_id")?,
        context: context(row)?,
        action: action(row)?,
        reward: reward(row)?,
        propensity: row.real("propensity")?,
        policy_source: row
            .text_or_null("policy_source")?
            .as_deref()
            .and_then(PolicySource::parse),
        model_version: row.int_or_null("model_version")?,
        occurred_at: timestamp(row, "occurred_at")?,
        received_at: timestamp(row, "received_at")?,
    })
}

/// A stored API token (without its secret, which is never stored).
pub fn token_record(row: &impl Columns) -> Result<TokenRecord, StoreError> {
    let role = row.text("role")?;
    Ok(TokenRecord {
        id: row.text("id")?,
        name: row.text("name")?,
        role: Role::parse(&role)
            .ok_or_else(|| StoreError::corrupt(format!("stored role {role:?}")))?,
        user_id: row
            .text_or_null("user_id")?
            .map(|u| UserId::parse_stored(&u).map_err(StoreError::corrupt))
            .transpose()?,
        secret_hash: row.bytes("secret_hash")?,
        created_at: timestamp(row, "created_at")?,
        revoked_at: row
            .text_or_null("revoked_at")?
            .map(|t| Timestamp::parse(&t).map_err(StoreError::corrupt))
            .transpose()?,
    })
}

/// A retrain's data from its feedback rows (stored order) and the user's state row joined
/// with the published version, if any.
pub fn training_data(
    rows: &[impl Columns],
    state: Option<&impl Columns>,
) -> Result<TrainingData, StoreError> {
    let mut events = Vec::with_capacity(rows.len());
    let mut occurred_at = Vec::with_capacity(rows.len());
    for row in rows {
        events.push((
            row.text("event_id")?,
            Feedback {
                context: context(row)?,
                action: action(row)?,
                reward: reward(row)?,
                propensity: row.real_or_null("logged_propensity")?,
            },
        ));
        occurred_at.push(timestamp(row, "occurred_at")?);
    }
    let (mut published, mut latest_span) = (None, None);
    if let Some(r) = state {
        if r.text_or_null("policy")?.is_some() {
            published = Some(PublishedModel {
                model: policy(r)?,
                report: json(r, "report")?,
            });
        }
        if r.text_or_null("span")?.is_some() {
            latest_span = Some(json(r, "span")?);
        }
    }
    Ok(TrainingData {
        events,
        occurred_at,
        published,
        latest_span,
    })
}

/// A row of the users list: the user, its feedback count, its gate state and the published
/// version's columns, aliased (`v_verdict`, `v_reasons`, `v_events`, `v_ratio`) where
/// `user_state` has a column of the same name.
pub fn user_summary(row: &impl Columns) -> Result<UserSummaryRow, StoreError> {
    let active = match row.int_or_null("version")? {
        None => None,
        Some(version) => Some(VersionRow {
            version,
            trained_at: timestamp(row, "trained_at")?,
            published: row.flag("published")?,
            verdict: verdict(&row.text("v_verdict")?)?,
            reasons: json(row, "v_reasons")?,
            feedback_events: row.int("v_events")?,
            consistency_ratio: row.real_or_null("v_ratio")?,
            policy: policy(row)?,
            report: json(row, "report")?,
        }),
    };
    Ok(UserSummaryRow {
        user_id: user_id(row, "user_id")?,
        feedback_events: row.int("feedback_events")?,
        gate: gate_state(row)?,
        active,
    })
}

/// A row of `population_versions` as stored.
pub fn population_version(row: &impl Columns) -> Result<PopulationVersion, StoreError> {
    Ok(PopulationVersion {
        version: row.int("version")?,
        published: row.flag("published")?,
        contributors: json(row, "contributors")?,
        fingerprint: row.bytes("fingerprint")?,
        feedback_events: row.int("feedback_events")?,
        verdict: verdict(&row.text("verdict")?)?,
        reasons: json(row, "reasons")?,
        policy: policy(row)?,
        report: json(row, "report")?,
        trained_at: timestamp(row, "trained_at")?,
    })
}

/// A demonstration's context and designated action.
pub fn demonstration(row: &impl Columns) -> Result<Demonstration, StoreError> {
    Ok(Demonstration {
        context: context(row)?,
        action: action(row)?,
    })
}

/// Each of `users` with its demonstrations among `rows` (rows of other users are ignored),
/// in the order of `users`.
pub fn demonstrations_by_user(
    users: &[UserId],
    rows: &[impl Columns],
) -> Result<Vec<(UserId, Vec<Demonstration>)>, StoreError> {
    let position: std::collections::HashMap<&str, usize> = users
        .iter()
        .enumerate()
        .map(|(i, u)| (u.as_str(), i))
        .collect();
    let mut out: Vec<(UserId, Vec<Demonstration>)> =
        users.iter().map(|u| (u.clone(), Vec::new())).collect();
    for row in rows {
        if let Some(&i) = position.get(row.text("user_id")?.as_str()) {
            out[i].1.push(demonstration(row)?);
        }
    }
    Ok(out)
}

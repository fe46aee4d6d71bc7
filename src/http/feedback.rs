//! `POST /v1/users/{user_id}/feedback` and `POST /v1/users/{user_id}/demonstrations`.
//!
//! Both are idempotent by `event_id`: the same id with the same fields answers `200` with the
//! stored event; with other fields, `409`. A `201` is sent only once the event is committed.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::error::{ApiError, Problem};
use super::extract::{JsonBody, UserPath};
use super::parse::{self, Errors, Object};
use super::state::AppState;
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::EventId;
use crate::domain::timestamp::Timestamp;
use crate::serving::decision_id::DecisionIdError;
use crate::store::Appended;
use crate::store::demonstrations::{NewDemonstration, StoredDemonstration};
use crate::store::feedback::{NewFeedback, StoredFeedback};

/// Body of a feedback post: a `decision_id`, or a `context` and an `action`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum FeedbackRequest {
    /// Redeems a decision issued to this user; it carries the context, action and propensity.
    ByDecision(FeedbackByDecision),
    /// Gives the context and the action directly.
    ByContext(FeedbackByContext),
}

/// Feedback on a decision issued by this service.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct FeedbackByDecision {
    reward: Reward,
    /// A decision issued to this user, unexpired.
    decision_id: String,
    /// Unique per user; the decision id when absent.
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9._:-]{1,128}$")]
    event_id: Option<String>,
    /// When the user answered; defaults to the receipt time.
    occurred_at: Option<Timestamp>,
}

/// Feedback on an action the car took in a context.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct FeedbackByContext {
    reward: Reward,
    context: Context,
    action: Action,
    /// Unique per user; generated when absent.
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9._:-]{1,128}$")]
    event_id: Option<String>,
    /// When the user answered; defaults to the receipt time.
    occurred_at: Option<Timestamp>,
}

/// Body of a demonstration post.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct DemonstrationRequest {
    context: Context,
    action: Action,
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9._:-]{1,128}$")]
    event_id: Option<String>,
    occurred_at: Option<Timestamp>,
}

/// A fresh, time-ordered event id.
fn generated_event_id() -> Result<EventId, ApiError> {
    EventId::parse(&uuid::Uuid::now_v7().to_string()).map_err(|e| ApiError::Internal(e.detail))
}

/// Hash of the fields the client sent, in a fixed order.
fn fingerprint(parts: &[Option<String>]) -> [u8; 32] {
    let mut h = Sha256::new();
    for p in parts {
        match p {
            Some(s) => {
                h.update([1]);
                h.update((s.len() as u64).to_be_bytes());
                h.update(s.as_bytes());
            }
            None => h.update([0]),
        }
    }
    h.finalize().into()
}

fn context_text(c: &Context) -> String {
    c.values().map(|v| v.to_bits().to_string()).join(",")
}

fn answer<T>(outcome: Appended<T>) -> Result<(StatusCode, Json<T>), ApiError> {
    match outcome {
        Appended::Created(e) => Ok((StatusCode::CREATED, Json(e))),
        Appended::Duplicate(e) => Ok((StatusCode::OK, Json(e))),
        Appended::Conflict(detail) => Err(ApiError::Conflict(detail)),
    }
}

/// Stores the user's yes/no feedback and schedules a retrain.
#[utoipa::path(
    post,
    path = "/v1/users/{user_id}/feedback",
    tag = "feedback",
    params(("user_id" = String, Path, description = "The user", pattern = "^[A-Za-z0-9._:-]{1,128}$", min_length = 1, max_length = 128)),
    request_body = FeedbackRequest,
    responses(
        (status = 201, description = "Stored and durable", body = StoredFeedback),
        (status = 200, description = "Already stored with the same fields", body = StoredFeedback),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "event_id or decision already used with other fields", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid fields, or a bad, expired or foreign decision_id", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The database cannot take writes now", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn post_feedback(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    JsonBody(body): JsonBody,
) -> Result<(StatusCode, Json<StoredFeedback>), ApiError> {
    let mut errors = Errors::default();
    let fields = [
        "reward",
        "event_id",
        "decision_id",
        "context",
        "action",
        "occurred_at",
    ];
    let Some(obj) = Object::new(&body, "", &fields, &mut errors) else {
        return errors.finish(None);
    };
    let reward = obj
        .required("reward", &mut errors)
        .and_then(|v| parse::reward(v, "/reward", &mut errors));
    let event_id = obj
        .get("event_id")
        .and_then(|v| parse::event_id(v, "/event_id", &mut errors));
    let decision_id = obj
        .get("decision_id")
        .and_then(|v| parse::string(v, "/decision_id", "decision_id", &mut errors));
    let occurred_at = obj
        .get("occurred_at")
        .and_then(|v| parse::timestamp(v, "/occurred_at", "occurred_at", &mut errors));
    let context_value = obj.get("context");
    let action_value = obj.get("action");

    let now = Timestamp::now();
    let mut from_decision = None;
    if let Some(id) = decision_id {
        if context_value.is_some() {
            errors.push(
                "/context",
                "give either decision_id, or context and action, not both",
            );
        }
        if action_value.is_some() {
            errors.push(
                "/action",
                "give either decision_id, or context and action, not both",
            );
        }
        match state
            .decider
            .key()
            .verify(&user, id, now.unix_ms(), state.settings.decision_ttl_ms)
        {
            Ok(claims) => from_decision = Some(claims),
            Err(e) => errors.push(
                "/decision_id",
                match e {
                    DecisionIdError::Expired => "decision_id has expired".to_string(),
                    other => other.to_string(),
                },
            ),
        }
    } else if context_value.is_none() && action_value.is_none() {
        errors.push("", "give decision_id, or context and action");
    }
    let given_context = context_value.and_then(|v| parse::context(v, "/context", &mut errors));
    let given_action = action_value.and_then(|v| parse::action(v, "/action", &mut errors));
    if decision_id.is_none() {
        if context_value.is_some() && action_value.is_none() {
            errors.push("/action", "action is required with context");
        }
        if action_value.is_some() && context_value.is_none() {
            errors.push("/context", "context is required with action");
        }
    }
    let reward = errors.finish(reward)?;

    let (context, action, propensity, source, version) = match from_decision {
        Some(c) => (
            c.context,
            c.action,
            c.propensity(),
            Some(c.source),
            c.model_version,
        ),
        None => match (given_context, given_action) {
            (Some(c), Some(a)) => (c, a, 1.0, None, None),
            _ => {
                return Err(ApiError::field(
                    "",
                    "give decision_id, or context and action",
                ));
            }
        },
    };
    let event_id = match (event_id, decision_id) {
        (Some(e), _) => e,
        (None, Some(d)) => {
            EventId::parse(d).map_err(|e| ApiError::field("/decision_id", e.detail))?
        }
        (None, None) => generated_event_id()?,
    };
    let fingerprint = fingerprint(&[
        Some(reward.as_i64().to_string()),
        decision_id.map(str::to_string),
        given_context.as_ref().map(context_text),
        given_action.map(|a| a.as_str().to_string()),
        occurred_at.map(|t| t.to_rfc3339()),
    ]);
    let outcome = state
        .store
        .append_feedback(NewFeedback {
            user_id: user,
            event_id,
            decision_id: decision_id.map(str::to_string),
            context,
            action,
            reward,
            propensity,
            policy_source: source,
            model_version: version,
            occurred_at: occurred_at.unwrap_or(now),
            received_at: now,
            fingerprint,
        })
        .await?;
    if matches!(outcome, Appended::Created(_)) {
        state.worker_notify.notify_waiters();
    }
    answer(outcome)
}

/// Stores one of the user's designated actions (their test set).
#[utoipa::path(
    post,
    path = "/v1/users/{user_id}/demonstrations",
    tag = "feedback",
    params(("user_id" = String, Path, description = "The user", pattern = "^[A-Za-z0-9._:-]{1,128}$", min_length = 1, max_length = 128)),
    request_body = DemonstrationRequest,
    responses(
        (status = 201, description = "Stored and durable", body = StoredDemonstration),
        (status = 200, description = "Already stored with the same fields", body = StoredDemonstration),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "event_id already used with other fields", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid fields", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The database cannot take writes now", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn post_demonstration(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    JsonBody(body): JsonBody,
) -> Result<(StatusCode, Json<StoredDemonstration>), ApiError> {
    let mut errors = Errors::default();
    let fields = ["context", "action", "event_id", "occurred_at"];
    let Some(obj) = Object::new(&body, "", &fields, &mut errors) else {
        return errors.finish(None);
    };
    let context = obj
        .required("context", &mut errors)
        .and_then(|v| parse::context(v, "/context", &mut errors));
    let action = obj
        .required("action", &mut errors)
        .and_then(|v| parse::action(v, "/action", &mut errors));
    let event_id = obj
        .get("event_id")
        .and_then(|v| parse::event_id(v, "/event_id", &mut errors));
    let occurred_at = obj
        .get("occurred_at")
        .and_then(|v| parse::timestamp(v, "/occurred_at", "occurred_at", &mut errors));
    let (context, action) = errors.finish(context.zip(action))?;
    let now = Timestamp::now();
    let fingerprint = fingerprint(&[
        Some(context_text(&context)),
        Some(action.as_str().to_string()),
        occurred_at.map(|t| t.to_rfc3339()),
    ]);
    let event_id = match event_id {
        Some(e) => e,
        None => generated_event_id()?,
    };
    let outcome = state
        .store
        .append_demonstration(NewDemonstration {
            user_id: user,
            event_id,
            context,
            action,
            occurred_at: occurred_at.unwrap_or(now),
            received_at: now,
            fingerprint,
        })
        .await?;
    answer(outcome)
}

//! `POST /v1/users/{user_id}/feedback` and `POST /v1/users/{user_id}/demonstrations`.
//!
//! Both are idempotent by `event_id`: the same id with the same fields answers `200` with the
//! stored event; with other fields, `409`. A `201` is sent only once the event is committed.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Deserialize;

use serde_json::Value;

use super::body::{self, Body, RequestBody};
use super::error::{ApiError, FieldError, Problem};
use super::extract::UserPath;
use super::fingerprint::{feedback_fingerprints, fingerprints};
use super::parse::{self, Errors, Object};
use super::responses::{BodyTooLarge, InvalidFields, MalformedJson, NotJson, WritesUnavailable};
use super::state::AppState;
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::EventId;
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::serving::decision_id::{DecisionIdError, check_text};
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
pub struct FeedbackByDecision {
    /// The user's answer.
    #[serde(deserialize_with = "body::reward")]
    pub reward: Reward,
    /// A decision issued to this user, unexpired.
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9_-]+$")]
    #[serde(deserialize_with = "decision_id_text")]
    pub decision_id: String,
    /// Unique per user; the decision id when absent.
    pub event_id: Option<EventId>,
    /// When the user answered; defaults to the receipt time.
    pub occurred_at: Option<Timestamp>,
}

/// Feedback on an action the car took in a context.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FeedbackByContext {
    /// The user's answer.
    #[serde(deserialize_with = "body::reward")]
    pub reward: Reward,
    /// The traffic context.
    pub context: Context,
    /// What the car did.
    pub action: Action,
    /// Unique per user; generated when absent.
    pub event_id: Option<EventId>,
    /// When the user answered; defaults to the receipt time.
    pub occurred_at: Option<Timestamp>,
}

impl RequestBody for FeedbackRequest {
    fn parse(bytes: &[u8]) -> Result<Self, serde_json::Error> {
        body::parse_without_nulls(bytes)
    }

    fn explain(value: &Value) -> Vec<FieldError> {
        let mut errors = Errors::default();
        let fields = [
            "reward",
            "event_id",
            "decision_id",
            "context",
            "action",
            "occurred_at",
        ];
        let Some(obj) = Object::new(value, "", &fields, &mut errors) else {
            return errors.into_vec();
        };
        if let Some(v) = obj.required("reward", &mut errors) {
            parse::reward(v, "/reward", &mut errors);
        }
        explain_event_fields(&obj, &mut errors);
        let decision_id = obj.get("decision_id");
        if let Some(v) = decision_id
            && let Some(text) = parse::string(v, "/decision_id", "decision_id", &mut errors)
            && let Err(e) = check_text(text)
        {
            errors.push("/decision_id", e);
        }
        let context = obj.get("context");
        let action = obj.get("action");
        if let Some(v) = context {
            parse::context(v, "/context", &mut errors);
        }
        if let Some(v) = action {
            parse::action(v, "/action", &mut errors);
        }
        let both = "give either decision_id, or context and action, not both";
        match (decision_id.is_some(), context.is_some(), action.is_some()) {
            (true, c, a) => {
                if c {
                    errors.push("/context", both);
                }
                if a {
                    errors.push("/action", both);
                }
            }
            (false, false, false) => errors.push("", "give decision_id, or context and action"),
            (false, true, false) => errors.push("/action", "action is required with context"),
            (false, false, true) => errors.push("/context", "context is required with action"),
            (false, true, true) => {}
        }
        errors.into_vec()
    }
}

/// A decision id's text, refused as [`check_text`] refuses it.
fn decision_id_text<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<String, D::Error> {
    let text = String::deserialize(deserializer)?;
    check_text(&text).map_err(serde::de::Error::custom)?;
    Ok(text)
}

/// Body of a demonstration post.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DemonstrationRequest {
    /// The traffic context.
    pub context: Context,
    /// The user's own choice in it.
    pub action: Action,
    /// Unique per user; generated when absent.
    pub event_id: Option<EventId>,
    /// When the user made it; defaults to the receipt time.
    pub occurred_at: Option<Timestamp>,
}

impl RequestBody for DemonstrationRequest {
    fn explain(value: &Value) -> Vec<FieldError> {
        let mut errors = Errors::default();
        let fields = ["context", "action", "event_id", "occurred_at"];
        let Some(obj) = Object::new(value, "", &fields, &mut errors) else {
            return errors.into_vec();
        };
        if let Some(v) = obj.required("context", &mut errors) {
            parse::context(v, "/context", &mut errors);
        }
        if let Some(v) = obj.required("action", &mut errors) {
            parse::action(v, "/action", &mut errors);
        }
        explain_event_fields(&obj, &mut errors);
        errors.into_vec()
    }
}

/// Explains the optional `event_id` and `occurred_at` both bodies share.
fn explain_event_fields(obj: &Object<'_>, errors: &mut Errors) {
    if let Some(v) = obj.get("event_id") {
        parse::event_id(v, "/event_id", errors);
    }
    if let Some(v) = obj.get("occurred_at") {
        parse::timestamp(v, "/occurred_at", "occurred_at", errors);
    }
}

/// A fresh, time-ordered event id.
fn generated_event_id() -> Result<EventId, ApiError> {
    EventId::parse(&uuid::Uuid::now_v7().to_string()).map_err(|e| ApiError::Internal(e.detail))
}

/// The answer to feedback on a decision whose id has expired: a retry of the event that
/// redeemed it is a retry like any other (`200` with the stored event); anything else is
/// refused.
async fn after_expiry(
    state: &AppState,
    user: &UserId,
    body: &FeedbackByDecision,
) -> Result<(StatusCode, Json<StoredFeedback>), ApiError> {
    let expired = || ApiError::field("/decision_id", "decision_id has expired");
    let event_id = match &body.event_id {
        Some(e) => e.clone(),
        None => EventId::parse(&body.decision_id).map_err(|_| expired())?,
    };
    let (fingerprint, _) =
        feedback_fingerprints(body.reward, Some(&body.decision_id), None, body.occurred_at);
    match state.store.stored_feedback(user, &event_id).await? {
        Some((stored, print)) if print == fingerprint => Ok((StatusCode::OK, Json(stored))),
        _ => Err(expired()),
    }
}

fn answer<T>(outcome: Appended<T>) -> Result<(StatusCode, Json<T>), ApiError> {
    match outcome {
        Appended::Created(e) => Ok((StatusCode::CREATED, Json(e))),
        Appended::Duplicate(e) => Ok((StatusCode::OK, Json(e))),
        Appended::Conflict(detail) => Err(ApiError::Conflict(detail)),
        // Redeeming a decision issued before an erasure would re-create the user.
        Appended::Refused(detail) => Err(ApiError::field("/decision_id", detail)),
    }
}

/// Stores the user's yes/no feedback and schedules a retrain.
#[utoipa::path(
    post,
    path = "/v1/users/{user_id}/feedback",
    tag = "feedback",
    params(("user_id" = UserId, Path, description = "The user")),
    request_body = FeedbackRequest,
    responses(
        (status = 201, description = "Stored and durable", body = StoredFeedback),
        (status = 200, description = "Already stored with the same fields", body = StoredFeedback),
        (status = 400, response = inline(MalformedJson)),
        (status = 409, description = "event_id or decision already used with other fields", body = Problem, content_type = "application/problem+json"),
        (status = 413, response = inline(BodyTooLarge)),
        (status = 415, response = inline(NotJson)),
        (status = 422, description = "Invalid fields, or a bad, expired or foreign decision_id", body = Problem, content_type = "application/problem+json"),
        (status = 503, response = inline(WritesUnavailable)),
    )
)]
pub async fn post_feedback(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    Body(body): Body<FeedbackRequest>,
) -> Result<(StatusCode, Json<StoredFeedback>), ApiError> {
    let now = Timestamp::now();
    let (reward, event_id, occurred_at) = match &body {
        FeedbackRequest::ByDecision(b) => (b.reward, b.event_id.clone(), b.occurred_at),
        FeedbackRequest::ByContext(b) => (b.reward, b.event_id.clone(), b.occurred_at),
    };
    let (decision_id, issued_ms, given, context, action, propensity, source, version) = match &body
    {
        FeedbackRequest::ByDecision(b) => {
            let verified = state.decider.key().verify(
                &user,
                &b.decision_id,
                now.unix_ms(),
                state.settings.decision_ttl_ms,
            );
            let claims = match verified {
                Ok(claims) => claims,
                Err(DecisionIdError::Expired) => return after_expiry(&state, &user, b).await,
                Err(other) => return Err(ApiError::field("/decision_id", other.to_string())),
            };
            (
                Some(b.decision_id.as_str()),
                Some(claims.issued_ms),
                None,
                claims.context,
                claims.action,
                claims.propensity,
                Some(claims.source),
                claims.model_version,
            )
        }
        FeedbackRequest::ByContext(b) => (
            None,
            None,
            Some((b.context, b.action)),
            b.context,
            b.action,
            1.0,
            None,
            None,
        ),
    };
    let event_id = match (event_id, decision_id) {
        (Some(e), _) => e,
        (None, Some(d)) => {
            EventId::parse(d).map_err(|e| ApiError::field("/decision_id", e.detail))?
        }
        (None, None) => generated_event_id()?,
    };
    let (fingerprint, legacy_fingerprints) =
        feedback_fingerprints(reward, decision_id, given, occurred_at);
    let outcome = state
        .store
        .append_feedback(NewFeedback {
            user_id: user,
            event_id,
            decision_id: decision_id.map(str::to_string),
            issued_ms,
            context,
            action,
            reward,
            propensity,
            policy_source: source,
            model_version: version,
            occurred_at: occurred_at.unwrap_or(now),
            received_at: now,
            fingerprint,
            legacy_fingerprints,
        })
        .await?;
    if matches!(outcome, Appended::Created(_)) {
        state.metrics.record_feedback();
        state.worker_notify.notify_waiters();
    }
    answer(outcome)
}

/// Stores one of the user's designated actions (their test set).
#[utoipa::path(
    post,
    path = "/v1/users/{user_id}/demonstrations",
    tag = "feedback",
    params(("user_id" = UserId, Path, description = "The user")),
    request_body = DemonstrationRequest,
    responses(
        (status = 201, description = "Stored and durable", body = StoredDemonstration),
        (status = 200, description = "Already stored with the same fields", body = StoredDemonstration),
        (status = 400, response = inline(MalformedJson)),
        (status = 409, description = "event_id already used with other fields", body = Problem, content_type = "application/problem+json"),
        (status = 413, response = inline(BodyTooLarge)),
        (status = 415, response = inline(NotJson)),
        (status = 422, response = inline(InvalidFields)),
        (status = 503, response = inline(WritesUnavailable)),
    )
)]
pub async fn post_demonstration(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    Body(body): Body<DemonstrationRequest>,
) -> Result<(StatusCode, Json<StoredDemonstration>), ApiError> {
    let DemonstrationRequest {
        context,
        action,
        event_id,
        occurred_at,
    } = body;
    let now = Timestamp::now();
    let (fingerprint, legacy_fingerprints) = fingerprints(Some(&context), |c| {
        vec![
            c,
            Some(action.as_str().to_string()),
            occurred_at.map(|t| t.to_rfc3339()),
        ]
    });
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
            legacy_fingerprints,
        })
        .await?;
    answer(outcome)
}

//! `POST /v1/users/{user_id}/decisions` and `POST /v1/decisions/batch`.

use axum::extract::State;
use axum::response::Response;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::body::{Body, RequestBody};
use super::error::{ApiError, FieldError, Problem};
use super::extract::UserPath;
use super::parse::{self, Errors, Object};
use super::responses::{BodyTooLarge, InvalidFields, MalformedJson, NotJson};
use super::state::AppState;
use super::{BATCH_BODY_LIMIT, json};
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::serving::decide::Decision;

/// About the size of one decision's JSON; ids of up to 24 characters fit.
const DECISION_BYTES: usize = 352;

/// Most queries in one batch.
pub const MAX_BATCH: usize = 1000;

/// Body of a decision request.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DecisionRequest {
    /// The traffic context.
    pub context: Context,
    /// Pick an arm uniformly at random (propensity 0.5), as in data collection.
    #[schema(default = false)]
    pub explore: Option<bool>,
}

impl RequestBody for DecisionRequest {
    fn explain(value: &Value) -> Vec<FieldError> {
        let mut errors = Errors::default();
        if let Some(obj) = Object::new(value, "", &["context", "explore"], &mut errors) {
            decision_fields(&obj, &mut errors);
        }
        errors.into_vec()
    }
}

/// One query of a batch.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchQuery {
    /// The user.
    pub user_id: UserId,
    /// The traffic context.
    pub context: Context,
    /// As in a single decision request.
    #[schema(default = false)]
    pub explore: Option<bool>,
}

/// Body of a batch request.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    /// The queries, answered in order.
    #[schema(max_items = 1000)]
    #[serde(deserialize_with = "at_most_a_batch")]
    pub queries: Vec<BatchQuery>,
}

/// The queries of a batch, refused beyond [`MAX_BATCH`].
fn at_most_a_batch<'de, D: serde::Deserializer<'de>>(
    deserializer: D,
) -> Result<Vec<BatchQuery>, D::Error> {
    let queries = Vec::<BatchQuery>::deserialize(deserializer)?;
    if queries.len() > MAX_BATCH {
        return Err(serde::de::Error::custom(format!(
            "at most {MAX_BATCH} queries, got {}",
            queries.len()
        )));
    }
    Ok(queries)
}

impl RequestBody for BatchRequest {
    fn explain(value: &Value) -> Vec<FieldError> {
        let mut errors = Errors::default();
        explain_batch(value, &mut errors);
        errors.into_vec()
    }
}

/// Answer of a batch request.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct BatchResponse {
    /// The decisions, in the order of the queries.
    pub decisions: Vec<Decision>,
}

/// Explains the fields `{context, explore?}` of `obj`.
fn decision_fields(obj: &Object<'_>, errors: &mut Errors) {
    if let Some(v) = obj.required("context", errors) {
        parse::context(v, &obj.pointer("context"), errors);
    }
    if let Some(v) = obj.get("explore") {
        parse::boolean(v, &obj.pointer("explore"), "explore", errors);
    }
}

/// Decides for one user.
#[utoipa::path(
    post,
    path = "/v1/users/{user_id}/decisions",
    tag = "decisions",
    params(("user_id" = UserId, Path, description = "The user")),
    request_body = DecisionRequest,
    responses(
        (status = 200, description = "The decision", body = Decision),
        (status = 400, response = inline(MalformedJson)),
        (status = 413, response = inline(BodyTooLarge)),
        (status = 415, response = inline(NotJson)),
        (status = 422, response = inline(InvalidFields)),
    )
)]
pub async fn decide(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    Body(body): Body<DecisionRequest>,
) -> Result<Response, ApiError> {
    let explore = body.explore.unwrap_or(false);
    let decision = state.decider.decide(&user, body.context, explore).await?;
    state.metrics.record_decision(&decision);
    json::written(DECISION_BYTES, |out| json::write_decision(out, &decision))
}

/// Decides for many users at once.
#[utoipa::path(
    post,
    path = "/v1/decisions/batch",
    tag = "decisions",
    request_body = BatchRequest,
    responses(
        (status = 200, description = "The decisions, in query order", body = BatchResponse),
        (status = 400, response = inline(MalformedJson)),
        (status = 413, response = inline(BodyTooLarge)),
        (status = 415, response = inline(NotJson)),
        (status = 422, description = "Invalid fields; the pointer names the query", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn batch(
    State(state): State<AppState>,
    Body(body): Body<BatchRequest, BATCH_BODY_LIMIT>,
) -> Result<Response, ApiError> {
    let mut decisions = Vec::with_capacity(body.queries.len());
    for q in body.queries {
        let explore = q.explore.unwrap_or(false);
        decisions.push(state.decider.decide(&q.user_id, q.context, explore).await?);
    }
    // Counted once the whole batch is answered: a failed batch serves nothing.
    for decision in &decisions {
        state.metrics.record_decision(decision);
    }
    let capacity = 16 + decisions.len() * (DECISION_BYTES + 1);
    json::written(capacity, |out| json::write_batch(out, &decisions))
}

/// Explains a batch body query by query.
fn explain_batch(body: &Value, errors: &mut Errors) {
    let Some(obj) = Object::new(body, "", &["queries"], errors) else {
        return;
    };
    let Some(list) = obj.required("queries", errors) else {
        return;
    };
    let Some(items) = list.as_array() else {
        errors.push(
            "/queries",
            format!("queries must be an array, got {}", parse::kind(list)),
        );
        return;
    };
    if items.len() > MAX_BATCH {
        errors.push(
            "/queries",
            format!("at most {MAX_BATCH} queries, got {}", items.len()),
        );
        return;
    }
    for (i, item) in items.iter().enumerate() {
        let base = format!("/queries/{i}");
        let Some(q) = Object::new(item, &base, &["user_id", "context", "explore"], errors) else {
            continue;
        };
        if let Some(v) = q.required("user_id", errors) {
            parse::user_id(v, &q.pointer("user_id"), errors);
        }
        decision_fields(&q, errors);
    }
}

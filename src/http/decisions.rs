//! `POST /v1/users/{user_id}/decisions` and `POST /v1/decisions/batch`.

use axum::extract::State;
use axum::response::Response;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::error::{ApiError, Problem};
use super::extract::{RawJson, UserPath};
use super::parse::{self, Errors, Object};
use super::state::AppState;
use super::{BATCH_BODY_LIMIT, json};
use crate::domain::context::Context;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;
use crate::serving::decide::Decision;

/// About the size of one decision's JSON; ids of up to 24 characters fit.
const DECISION_BYTES: usize = 352;

/// Most queries in one batch.
pub const MAX_BATCH: usize = 1000;

/// Body of a decision request.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct DecisionRequest {
    context: Context,
    /// Pick an arm uniformly at random (propensity 0.5), as in data collection.
    #[schema(default = false)]
    explore: Option<bool>,
}

/// One query of a batch.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct BatchQuery {
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9._:-]{1,128}$")]
    user_id: String,
    context: Context,
    #[schema(default = false)]
    explore: Option<bool>,
}

/// Body of a batch request.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[expect(
    dead_code,
    reason = "documents the request schema; bodies are parsed by `parse`"
)]
pub struct BatchRequest {
    #[schema(max_items = 1000)]
    queries: Vec<BatchQuery>,
}

/// Answer of a batch request.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct BatchResponse {
    /// The decisions, in the order of the queries.
    pub decisions: Vec<Decision>,
}

/// Parses `{context, explore?}` at `base`.
fn decision_fields(obj: &Object<'_>, errors: &mut Errors) -> (Option<Context>, bool) {
    let context = obj
        .required("context", errors)
        .and_then(|v| parse::context(v, &obj.pointer("context"), errors));
    let explore = obj
        .get("explore")
        .map_or(Some(false), |v| {
            parse::boolean(v, &obj.pointer("explore"), "explore", errors)
        })
        .unwrap_or(false);
    (context, explore)
}

/// Decides for one user.
#[utoipa::path(
    post,
    path = "/v1/users/{user_id}/decisions",
    tag = "decisions",
    params(("user_id" = String, Path, description = "The user", pattern = "^[A-Za-z0-9._:-]{1,128}$", min_length = 1, max_length = 128)),
    request_body = DecisionRequest,
    responses(
        (status = 200, description = "The decision", body = Decision),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid fields", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn decide(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    body: RawJson,
) -> Result<Response, ApiError> {
    let (context, explore) = match fast_parse(&body.0) {
        Some(valid) => valid,
        None => parse_decision(&body.value()?)?,
    };
    let decision = state.decider.decide(&user, context, explore).await?;
    state.metrics.record_decision(decision.policy.source);
    json::written(DECISION_BYTES, |out| json::write_decision(out, &decision))
}

/// The common case, a valid body, parsed straight into its fields; `None` for anything else,
/// which [`parse_decision`] then explains field by field.
fn fast_parse(bytes: &[u8]) -> Option<(Context, bool)> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Body {
        context: Context,
        explore: Option<bool>,
    }
    let body: Body = serde_json::from_slice(bytes).ok()?;
    Some((body.context, body.explore.unwrap_or(false)))
}

/// `{context, explore?}` with an error for every bad field.
fn parse_decision(body: &Value) -> Result<(Context, bool), ApiError> {
    let mut errors = Errors::default();
    let parsed = Object::new(body, "", &["context", "explore"], &mut errors)
        .map(|obj| decision_fields(&obj, &mut errors));
    let parsed = match parsed {
        Some((Some(c), e)) => Some((c, e)),
        _ => None,
    };
    errors.finish(parsed)
}

/// Decides for many users at once.
#[utoipa::path(
    post,
    path = "/v1/decisions/batch",
    tag = "decisions",
    request_body = BatchRequest,
    responses(
        (status = 200, description = "The decisions, in query order", body = BatchResponse),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid fields; the pointer names the query", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn batch(
    State(state): State<AppState>,
    body: RawJson<BATCH_BODY_LIMIT>,
) -> Result<Response, ApiError> {
    let queries = match fast_parse_batch(&body.0) {
        Some(valid) => valid,
        None => parse_batch(&body.value()?)?,
    };
    let mut decisions = Vec::with_capacity(queries.len());
    let mut by_source = [0u64; 3];
    for (user, context, explore) in queries {
        let decision = state.decider.decide(&user, context, explore).await?;
        by_source[decision.policy.source as usize] += 1;
        decisions.push(decision);
    }
    for source in [
        PolicySource::Personal,
        PolicySource::Population,
        PolicySource::Default,
    ] {
        state
            .metrics
            .record_decisions(source, by_source[source as usize]);
    }
    let capacity = 16 + decisions.len() * (DECISION_BYTES + 1);
    json::written(capacity, |out| json::write_batch(out, &decisions))
}

/// A valid batch parsed straight into its queries; `None` for anything else, which
/// [`parse_batch`] then explains query by query.
fn fast_parse_batch(bytes: &[u8]) -> Option<Vec<(UserId, Context, bool)>> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Query<'a> {
        #[serde(borrow)]
        user_id: std::borrow::Cow<'a, str>,
        context: Context,
        explore: Option<bool>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Body<'a> {
        #[serde(borrow)]
        queries: Vec<Query<'a>>,
    }
    let body: Body<'_> = serde_json::from_slice(bytes).ok()?;
    if body.queries.len() > MAX_BATCH {
        return None;
    }
    body.queries
        .into_iter()
        .map(|q| {
            Some((
                UserId::parse(&q.user_id).ok()?,
                q.context,
                q.explore.unwrap_or(false),
            ))
        })
        .collect()
}

fn parse_batch(body: &Value) -> Result<Vec<(UserId, Context, bool)>, ApiError> {
    let mut errors = Errors::default();
    let Some(obj) = Object::new(body, "", &["queries"], &mut errors) else {
        return errors.finish(None);
    };
    let Some(list) = obj.required("queries", &mut errors) else {
        return errors.finish(None);
    };
    let Some(items) = list.as_array() else {
        errors.push(
            "/queries",
            format!("queries must be an array, got {}", parse::kind(list)),
        );
        return errors.finish(None);
    };
    if items.len() > MAX_BATCH {
        errors.push(
            "/queries",
            format!("at most {MAX_BATCH} queries, got {}", items.len()),
        );
        return errors.finish(None);
    }
    let mut out = Vec::with_capacity(items.len());
    for (i, item) in items.iter().enumerate() {
        let base = format!("/queries/{i}");
        let Some(q) = Object::new(item, &base, &["user_id", "context", "explore"], &mut errors)
        else {
            continue;
        };
        let user = q
            .required("user_id", &mut errors)
            .and_then(|v| parse::user_id(v, &q.pointer("user_id"), &mut errors));
        let (context, explore) = decision_fields(&q, &mut errors);
        if let (Some(u), Some(c)) = (user, context) {
            out.push((u, c, explore));
        }
    }
    errors.finish(Some(out))
}

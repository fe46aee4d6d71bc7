//! `GET /v1/exploration`, `PUT /v1/exploration`: the fleet-wide exploration switch. An admin
//! switches exploration off (or on again) for every process at once; each process polls the
//! stored switch, so the others follow within a second.

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::body::{Body, RequestBody};
use super::error::{ApiError, FieldError};
use super::parse::{self, Errors, Object};
use super::responses::{InvalidFields, MalformedJson, NotJson};
use super::state::AppState;
use crate::serving::exploration::Strategy;

/// Body of a switch.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExplorationRequest {
    /// `false`: `explore: true` answers greedily, with `explored: false`; `true`: as configured.
    pub enabled: bool,
}

impl RequestBody for ExplorationRequest {
    fn explain(value: &Value) -> Vec<FieldError> {
        let mut errors = Errors::default();
        if let Some(obj) = Object::new(value, "", &["enabled"], &mut errors)
            && let Some(v) = obj.required("enabled", &mut errors)
        {
            parse::boolean(v, "/enabled", "enabled", &mut errors);
        }
        errors.into_vec()
    }
}

/// The switch, and what `explore: true` does in this process while it is on.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ExplorationView {
    /// Whether `explore: true` explores (fleet-wide, stored).
    pub enabled: bool,
    /// The strategy `explore: true` gets while enabled (`--exploration` of this process).
    pub strategy: Strategy,
    /// ε of the `epsilon` strategy, and of `thompson` for a model without an ensemble;
    /// null under `uniform`.
    pub epsilon: Option<f64>,
    /// Members of each model's ensemble under `thompson`; null under another.
    pub ensemble_size: Option<u32>,
    /// The least propensity `thompson` gives either arm; null under another.
    pub min_propensity: Option<f64>,
}

fn view(state: &AppState, enabled: bool) -> ExplorationView {
    let exploration = state.decider.settings().exploration;
    let thompson = exploration.strategy() == Strategy::Thompson;
    ExplorationView {
        enabled,
        strategy: exploration.strategy(),
        epsilon: (exploration.strategy() != Strategy::Uniform).then(|| exploration.epsilon()),
        ensemble_size: thompson.then(|| exploration.ensemble_members()),
        min_propensity: thompson.then(|| exploration.min_propensity()),
    }
}

/// The exploration switch.
#[utoipa::path(get, path = "/v1/exploration", tag = "exploration",
    responses((status = 200, description = "The switch", body = ExplorationView)))]
pub async fn get_switch(State(state): State<AppState>) -> Result<Json<ExplorationView>, ApiError> {
    let enabled = state.store.exploration_enabled().await?;
    Ok(Json(view(&state, enabled)))
}

/// Switches exploration on or off for the whole fleet; every process follows within a second.
#[utoipa::path(put, path = "/v1/exploration", tag = "exploration",
    request_body = ExplorationRequest,
    responses(
        (status = 200, description = "Stored; this process follows at once", body = ExplorationView),
        (status = 400, response = inline(MalformedJson)),
        (status = 415, response = inline(NotJson)),
        (status = 422, response = inline(InvalidFields)),
    ))]
pub async fn put_switch(
    State(state): State<AppState>,
    Body(body): Body<ExplorationRequest>,
) -> Result<Json<ExplorationView>, ApiError> {
    state.store.set_exploration_enabled(body.enabled).await?;
    state.decider.set_exploration_enabled(body.enabled);
    tracing::info!(enabled = body.enabled, "exploration switched");
    Ok(Json(view(&state, body.enabled)))
}

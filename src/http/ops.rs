//! Operations endpoints: liveness, readiness, metrics, the OpenAPI document.

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use super::error::{ApiError, Problem};
use super::state::AppState;

/// The committed OpenAPI document, served as is.
pub const OPENAPI_JSON: &str = include_str!("../../openapi/openapi.json");

/// Liveness answer.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: String,
}

/// Readiness answer.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Ready {
    /// `ready`.
    pub status: String,
    /// The database engine: `sqlite` or `postgresql`.
    pub database: String,
    /// The SQLite library the driver links, or the PostgreSQL server's version.
    pub database_version: String,
    /// The SQLite library the driver links (SQLite only; `database_version` says the same).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sqlite_version: Option<String>,
    /// Migrations applied to the database.
    pub migrations_applied: i64,
    /// Migrations this build embeds.
    pub migrations_expected: i64,
    /// Every published model is in memory.
    pub models_loaded: bool,
}

/// The process is up.
#[utoipa::path(get, path = "/healthz", tag = "operations", security(()),
    responses((status = 200, description = "Alive", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
    })
}

/// The database is reachable and migrated.
#[utoipa::path(get, path = "/readyz", tag = "operations", security(()),
    responses(
        (status = 200, description = "Ready", body = Ready),
        (status = 503, description = "Not ready", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn readyz(State(state): State<AppState>) -> Result<Json<Ready>, ApiError> {
    let r = state.store.readiness().await?;
    if r.migrations_applied < r.migrations_expected {
        return Err(ApiError::Unavailable(format!(
            "{} of {} migrations applied",
            r.migrations_applied, r.migrations_expected
        )));
    }
    Ok(Json(Ready {
        status: "ready".into(),
        database: r.engine.to_string(),
        sqlite_version: (r.engine == "sqlite").then(|| r.version.clone()),
        database_version: r.version,
        migrations_applied: r.migrations_applied,
        migrations_expected: r.migrations_expected,
        models_loaded: state.cache.is_warm(),
    }))
}

/// Prometheus text format.
#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses((status = 200, description = "Metrics", body = String, content_type = "text/plain")))]
pub async fn metrics(State(state): State<AppState>) -> Response {
    if let Ok(n) = state.store.pending_retrains().await {
        state.metrics.retrain_queue.set(n);
    }
    (
        StatusCode::OK,
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        state.metrics.encode(),
    )
        .into_response()
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "operations", security(()),
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object, content_type = "application/json")))]
pub async fn openapi() -> Response {
    (
        StatusCode::OK,
        [(header::CONTENT_TYPE, "application/json")],
        OPENAPI_JSON,
    )
        .into_response()
}

//! Reading model state: a user's model and versions, the population model.

use axum::Json;
use axum::extract::State;
use serde::Serialize;

use super::error::{ApiError, Problem};
use super::extract::{QueryParams, UserPath};
use super::responses::{BadUserId, UserNotFound};
use super::state::AppState;
use crate::domain::ids::UserId;
use crate::domain::policy_source::PolicySource;
use crate::domain::timestamp::Timestamp;
use crate::learn::Demonstration;
use crate::learn::evaluation::test_accuracy;
use crate::learn::gate::Verdict;
use crate::learn::learner::LearnerName;
use crate::learn::model::Model;
use crate::learn::off_policy::OffPolicyReport;
use crate::learn::selection::{CandidateScore, PriorRecord, SelectionMethod};
use crate::learn::span::TrainingSpan;
use crate::learn::trainer::TrainingReport;
use crate::learn::trainer::{CurvePoint, StopReason};
use crate::metrics::DecisionTally;
use crate::store::models::{GateState, UserModelRow, VersionRow};
use crate::store::population::PopulationVersion;

/// A user's or the population's model status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Not enough data for the gate.
    Collecting,
    /// The gate refused; no published model.
    Gated,
    /// A published model serves.
    Active,
}

/// The latest gate verdict.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct GateView {
    /// Whether the latest run passed.
    pub passed: bool,
    /// The latest verdict; null before the first run.
    pub verdict: Option<Verdict>,
    /// One line per evaluated step.
    pub reasons: Vec<String>,
    /// When it ran.
    pub evaluated_at: Option<Timestamp>,
    /// The span of events the latest run judged: the whole history, or the recent events
    /// when the user's tastes changed; null before the first run (and for the population).
    pub span: Option<TrainingSpan>,
}

/// Accuracies of a model (fractions).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Accuracy {
    /// On its training set, against implied true actions.
    pub train: Option<f64>,
    /// Held out: cross-validated under `cv` selection, on the hash split's validation side
    /// under `split`.
    pub validation: Option<f64>,
    /// On the user's current demonstrations.
    pub test: Option<f64>,
}

/// How a model was trained.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TrainingView {
    /// The learner that won model selection (`paper` for models from before the choice).
    pub learner: LearnerName,
    /// How it was chosen: `cv` (cross-validation, then refit on all the data) or `split`
    /// (the paper's hash split).
    pub selection: SelectionMethod,
    /// Every candidate scored, with its held-out accuracy; empty for a model trained before
    /// there was a choice.
    pub candidates: Vec<CandidateScore>,
    /// Steps taken: gradient steps for `paper`, Newton steps for a logistic learner.
    pub steps: u32,
    /// Why it stopped.
    pub stop_reason: StopReason,
    /// The learning curve of the (re)fit, at most 100 points; null for a learner without
    /// one (the logistic learners converge in a few Newton steps).
    pub curve: Option<Vec<CurvePoint>>,
    /// The span of the user's events it was trained on (null for models from before
    /// spans), with the consistency ratio of the span and of the whole history.
    pub span: Option<TrainingSpan>,
    /// The population model frozen into this one as its prior: its version, the events it
    /// counts for (chosen on held-out answers) and the personal share; null without one.
    pub prior: Option<PriorRecord>,
    /// Off-policy estimates of the coin and of the model published before, on the logged
    /// decisions with known propensities (each candidate's own is in `candidates`); null for
    /// models from before the estimates.
    pub off_policy: Option<OffPolicyReport>,
    /// Bootstrap members published beside the model for Thompson sampling; 0 without an
    /// ensemble.
    pub ensemble_members: u32,
}

/// `GET /v1/users/{user_id}/model`.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct UserModel {
    /// The user.
    pub user_id: String,
    /// `active` while a published model exists, even if the latest candidate failed.
    pub status: Status,
    /// Which policy serves this user's decisions now.
    pub policy_source: PolicySource,
    /// The published version.
    pub active_version: Option<i64>,
    /// A retrain is waiting or running.
    pub pending_retrain: bool,
    /// Stored feedback events.
    pub feedback_events: i64,
    /// Stored demonstrations.
    pub demonstrations: i64,
    /// Consistency ratio at the latest gate run; null with no same-context pair.
    pub consistency_ratio: Option<f64>,
    /// The latest gate verdict.
    pub gate: GateView,
    /// Of the active version (or the latest candidate when none is active).
    pub accuracy: Accuracy,
    /// When that model was trained.
    pub trained_at: Option<Timestamp>,
    /// How that model was trained.
    pub training: Option<TrainingView>,
}

/// One trained candidate.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct VersionView {
    /// Version number.
    pub version: i64,
    /// When it was trained.
    pub trained_at: Timestamp,
    /// Whether it was published.
    pub published: bool,
    /// The gate's verdict on it.
    pub verdict: Verdict,
    /// The gate's reasons.
    pub reasons: Vec<String>,
    /// Feedback events it was trained from.
    pub feedback_events: i64,
    /// Their consistency ratio.
    pub consistency_ratio: Option<f64>,
    /// Its accuracies; test on the current demonstrations.
    pub accuracy: Accuracy,
    /// How it was trained.
    pub training: TrainingView,
}

/// `GET /v1/users/{user_id}/model/versions`.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct VersionPage {
    /// Newest first.
    pub versions: Vec<VersionView>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

/// `GET /v1/population/model`.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PopulationModel {
    /// `active` once a population model is published.
    pub status: Status,
    /// The published version.
    pub active_version: Option<i64>,
    /// Users whose feedback it was trained on.
    pub contributors: Vec<String>,
    /// Events in its training sample.
    pub feedback_events: i64,
    /// The latest verdict (gate step 3).
    pub gate: GateView,
    /// Of the active version (or the latest candidate); test is null.
    pub accuracy: Accuracy,
    /// When it was trained.
    pub trained_at: Option<Timestamp>,
    /// How it was trained.
    pub training: Option<TrainingView>,
    /// The decisions this process served since it started, by policy source (each process
    /// counts its own).
    pub decisions: Vec<DecisionTally>,
}

pub(super) fn status_of(active: bool, gate: Option<&GateState>) -> Status {
    match (active, gate.map(|g| g.verdict)) {
        (true, _) => Status::Active,
        (false, Some(Verdict::Gated)) => Status::Gated,
        _ => Status::Collecting,
    }
}

fn gate_view(gate: Option<&GateState>) -> GateView {
    GateView {
        passed: gate.is_some_and(|g| g.verdict == Verdict::Passed),
        verdict: gate.map(|g| g.verdict),
        reasons: gate.map(|g| g.reasons.clone()).unwrap_or_default(),
        evaluated_at: gate.map(|g| g.evaluated_at),
        span: gate.and_then(|g| g.span.clone()),
    }
}

pub(super) fn accuracy_of(v: Option<&VersionRow>, demos: &[Demonstration]) -> Accuracy {
    Accuracy {
        train: v.map(|v| v.report.train_accuracy),
        validation: v.map(|v| v.report.validation_accuracy),
        test: v.and_then(|v| test_accuracy(&v.policy, demos)),
    }
}

fn training_view(report: &TrainingReport, model: &Model) -> TrainingView {
    TrainingView {
        ensemble_members: model.members() as u32,
        learner: report.learner,
        selection: report.selection,
        candidates: report.candidates.clone(),
        steps: report.steps,
        stop_reason: report.stop_reason,
        curve: (report.learner == LearnerName::Paper).then(|| report.curve.clone()),
        prior: report.prior.clone(),
        span: report.span.clone(),
        off_policy: report.off_policy,
    }
}

/// A user's model state and accuracy.
#[utoipa::path(
    get,
    path = "/v1/users/{user_id}/model",
    tag = "models",
    params(("user_id" = UserId, Path, description = "The user")),
    responses(
        (status = 200, description = "The model state", body = UserModel),
        (status = 404, response = inline(UserNotFound)),
        (status = 422, response = inline(BadUserId)),
    )
)]
pub async fn user_model(
    State(state): State<AppState>,
    UserPath(user): UserPath,
) -> Result<Json<UserModel>, ApiError> {
    let row = state
        .store
        .user_model(&user)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no data is stored for user {user}")))?;
    Ok(Json(user_model_view(&state, &user, &row)))
}

/// What the model endpoint answers for `user`, whose stored state is `row`; the dashboard's
/// user page shows the same.
pub fn user_model_view(state: &AppState, user: &UserId, row: &UserModelRow) -> UserModel {
    let shown = row.active.as_ref().or(row.latest.as_ref());
    let policy_source = if row.active.is_some() {
        PolicySource::Personal
    } else if state.cache.population().is_some() {
        PolicySource::Population
    } else {
        PolicySource::Default
    };
    UserModel {
        user_id: user.to_string(),
        status: status_of(row.active.is_some(), row.gate.as_ref()),
        policy_source,
        active_version: row.active.as_ref().map(|v| v.version),
        pending_retrain: row.pending_retrain,
        feedback_events: row.feedback_events,
        demonstrations: row.demonstrations.len() as i64,
        consistency_ratio: row.gate.as_ref().and_then(|g| g.consistency_ratio),
        gate: gate_view(row.gate.as_ref()),
        accuracy: accuracy_of(shown, &row.demonstrations),
        trained_at: shown.map(|v| v.trained_at),
        training: shown.map(|v| training_view(&v.report, &v.policy)),
    }
}

/// A user's trained candidates, newest first.
#[utoipa::path(
    get,
    path = "/v1/users/{user_id}/model/versions",
    tag = "models",
    params(
        ("user_id" = UserId, Path, description = "The user"),
        ("limit" = Option<u32>, Query, description = "Page size, 1 to 50 (default 20)", minimum = 1, maximum = 50),
        ("cursor" = Option<String>, Query, description = "next_cursor of the previous page", pattern = "^[0-9]{1,18}$"),
    ),
    responses(
        (status = 200, description = "A page of versions", body = VersionPage),
        (status = 404, response = inline(UserNotFound)),
        (status = 422, description = "Bad user_id, limit or cursor", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn versions(
    State(state): State<AppState>,
    UserPath(user): UserPath,
    query: QueryParams,
) -> Result<Json<VersionPage>, ApiError> {
    let limit = query.limit(20, 50)?;
    let before = match query.get("cursor") {
        None => None,
        Some(text) => Some(
            text.parse::<i64>()
                .ok()
                // 0 is a cursor before every version: an empty page.
                .filter(|v| *v >= 0 && text.len() <= 18)
                .ok_or_else(|| {
                    ApiError::field(
                        "/cursor",
                        format!("cursor must be a next_cursor value, got {text:?}"),
                    )
                })?,
        ),
    };
    let row = state
        .store
        .user_model(&user)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no data is stored for user {user}")))?;
    let rows = state.store.versions(&user, before, limit + 1).await?;
    let more = rows.len() > limit as usize;
    let versions: Vec<VersionView> = rows
        .iter()
        .take(limit as usize)
        .map(|v| version_view(v, &row.demonstrations))
        .collect();
    let next_cursor = if more {
        versions.last().map(|v| v.version.to_string())
    } else {
        None
    };
    Ok(Json(VersionPage {
        versions,
        next_cursor,
    }))
}

/// A trained candidate as the versions endpoint shows it, tested on `demos`.
pub fn version_view(v: &VersionRow, demos: &[Demonstration]) -> VersionView {
    VersionView {
        version: v.version,
        trained_at: v.trained_at,
        published: v.published,
        verdict: v.verdict,
        reasons: v.reasons.clone(),
        feedback_events: v.feedback_events,
        consistency_ratio: v.consistency_ratio,
        accuracy: accuracy_of(Some(v), demos),
        training: training_view(&v.report, &v.policy),
    }
}

fn population_accuracy(v: Option<&PopulationVersion>) -> Accuracy {
    Accuracy {
        train: v.map(|v| v.report.train_accuracy),
        validation: v.map(|v| v.report.validation_accuracy),
        test: None,
    }
}

/// The population model's state.
#[utoipa::path(
    get,
    path = "/v1/population/model",
    tag = "models",
    responses((status = 200, description = "The population model state", body = PopulationModel))
)]
pub async fn population(State(state): State<AppState>) -> Result<Json<PopulationModel>, ApiError> {
    Ok(Json(population_view(&state).await?))
}

/// What the population endpoint answers; the dashboard's fleet page shows the same.
pub async fn population_view(state: &AppState) -> Result<PopulationModel, ApiError> {
    let row = state.store.population_model().await?;
    let shown = row.active.as_ref().or(row.latest.as_ref());
    let gate = row.latest.as_ref().map(|v| GateState {
        verdict: v.verdict,
        reasons: v.reasons.clone(),
        consistency_ratio: None,
        span: None,
        evaluated_at: v.trained_at,
    });
    Ok(PopulationModel {
        status: status_of(row.active.is_some(), gate.as_ref()),
        active_version: row.active.as_ref().map(|v| v.version),
        contributors: shown.map(|v| v.contributors.clone()).unwrap_or_default(),
        feedback_events: shown.map_or(0, |v| v.feedback_events),
        gate: gate_view(gate.as_ref()),
        accuracy: population_accuracy(shown),
        trained_at: shown.map(|v| v.trained_at),
        training: shown.map(|v| training_view(&v.report, &v.policy)),
        decisions: state.metrics.decisions_by_source(),
    })
}

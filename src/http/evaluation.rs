//! `GET /v1/evaluation`: the paper's TABLE III over users with demonstrations.
//!
//! The matrix costs (users² × demonstrations) forward passes, so the last answer is cached
//! and reused until a model, a demonstration or a user changes (the cache's generation).

use std::sync::{Arc, Mutex};

use axum::Json;
use axum::extract::State;
use serde::Serialize;

use super::error::{ApiError, Problem};
use super::extract::QueryParams;
use super::state::AppState;
use crate::domain::ids::UserId;
use crate::learn::Demonstration;
use crate::learn::evaluation::{cross_matrix, customized_means, test_accuracy};
use crate::learn::model::Model;

/// Most users in one evaluation.
pub const MAX_USERS: usize = 200;

/// The cross-user evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Evaluation {
    /// Rows and columns, in this order.
    pub users: Vec<String>,
    /// `matrix[i][j]`: user j's active personal model on user i's demonstrations.
    pub matrix: Vec<Vec<Option<f64>>>,
    /// Mean of the non-null diagonal.
    pub customized_mean: Option<f64>,
    /// Mean of the non-null off-diagonal cells.
    pub non_customized_mean: Option<f64>,
    /// The population model on each user's demonstrations.
    pub population: Vec<Option<f64>>,
}

/// The last evaluation, with the users and cache generation it was computed for.
#[derive(Default)]
pub struct EvaluationCache {
    last: Mutex<Option<Cached>>,
}

struct Cached {
    users: Vec<UserId>,
    generation: u64,
    evaluation: Arc<Evaluation>,
}

fn parse_users(text: &str) -> Result<Vec<UserId>, ApiError> {
    let mut users = Vec::new();
    for part in text.split(',') {
        let user = UserId::parse(part).map_err(|e| ApiError::field("/users", e.detail))?;
        if users.contains(&user) {
            return Err(ApiError::field(
                "/users",
                format!("user {user} is listed twice"),
            ));
        }
        users.push(user);
    }
    if users.len() > MAX_USERS {
        return Err(ApiError::field(
            "/users",
            format!("at most {MAX_USERS} users, got {}", users.len()),
        ));
    }
    Ok(users)
}

/// The evaluation's query, for the document (parsed by [`QueryParams`]).
#[derive(utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct EvaluationQuery {
    /// Comma-separated user ids, at most 200; by default the first 200 users with
    /// demonstrations.
    #[param(schema_with = crate::domain::openapi::user_list_schema)]
    pub users: Option<String>,
}

/// The paper's TABLE III: customized versus non-customized accuracy.
#[utoipa::path(
    get,
    path = "/v1/evaluation",
    tag = "models",
    params(EvaluationQuery),
    responses(
        (status = 200, description = "The matrix and means", body = Evaluation),
        (status = 422, description = "Bad users list", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn evaluation(
    State(state): State<AppState>,
    query: QueryParams,
) -> Result<Json<Evaluation>, ApiError> {
    let evaluation = evaluate(&state, query.get("users")).await?;
    Ok(Json((*evaluation).clone()))
}

/// The evaluation of the comma-separated `users` (by default the first 200 with
/// demonstrations), from the cache while nothing it depends on changed; the dashboard's
/// evaluation page shows the same.
pub async fn evaluate(state: &AppState, users: Option<&str>) -> Result<Arc<Evaluation>, ApiError> {
    let users = match users {
        Some(text) => parse_users(text)?,
        None => {
            state
                .store
                .users_with_demonstrations(MAX_USERS as u32)
                .await?
        }
    };
    let generation = state.cache.generation();
    {
        let last = state
            .evaluation
            .last
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if let Some(c) = last.as_ref()
            && c.users == users
            && c.generation == generation
        {
            return Ok(Arc::clone(&c.evaluation));
        }
    }
    let demos = state.store.demonstrations(&users).await?;
    let mut models = Vec::with_capacity(users.len());
    for user in &users {
        models.push(
            state
                .decider
                .policy_for(user)
                .await?
                .and_then(|(source, p)| {
                    (source == crate::domain::policy_source::PolicySource::Personal)
                        .then_some(p.policy)
                }),
        );
    }
    let population = state.cache.population().map(|p| p.policy);
    let computed =
        tokio::task::spawn_blocking(move || compute(&demos, &models, population.as_ref()))
            .await
            .map_err(|e| ApiError::Internal(format!("evaluation failed: {e}")))?;
    let evaluation = Arc::new(Evaluation {
        users: users.iter().map(ToString::to_string).collect(),
        ..computed
    });
    *state
        .evaluation
        .last
        .lock()
        .unwrap_or_else(|p| p.into_inner()) = Some(Cached {
        users,
        generation,
        evaluation: Arc::clone(&evaluation),
    });
    Ok(evaluation)
}

fn compute(
    demos: &[(UserId, Vec<Demonstration>)],
    models: &[Option<Model>],
    population: Option<&Model>,
) -> Evaluation {
    let tests: Vec<&[Demonstration]> = demos.iter().map(|(_, d)| d.as_slice()).collect();
    let refs: Vec<Option<&Model>> = models.iter().map(Option::as_ref).collect();
    let matrix = cross_matrix(&tests, &refs);
    let (customized_mean, non_customized_mean) = customized_means(&matrix);
    Evaluation {
        users: Vec::new(),
        population: tests
            .iter()
            .map(|t| population.and_then(|p| test_accuracy(p, t)))
            .collect(),
        matrix,
        customized_mean,
        non_customized_mean,
    }
}

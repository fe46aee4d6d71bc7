//! `GET /v1/evaluation`: the paper's TABLE III over users with demonstrations.
//!
//! The matrix costs (users² × demonstrations) forward passes, so the last answer is cached
//! and reused until a model, a demonstration or a user changes (the cache's generation);
//! after a change, the cells whose demonstrations and model are unchanged are kept.

use std::sync::{Arc, Mutex};

use axum::Json;
use axum::extract::State;
use serde::Serialize;

use super::error::{ApiError, Problem};
use super::extract::QueryParams;
use super::state::AppState;
use crate::domain::ids::UserId;
use crate::learn::Demonstration;
use crate::learn::evaluation::{CrossMatrix, customized_means, test_accuracy};
use crate::learn::model::Model;

/// Store reads a full evaluation's test sets are split into: one a core here, leaving
/// SQLite's other readers to other requests.
const READS: usize = 2;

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
    matrix: Arc<CrossMatrix>,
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
    let previous = {
        let last = state
            .evaluation
            .last
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        match last.as_ref() {
            Some(c) if c.users == users && c.generation == generation => {
                return Ok(Arc::clone(&c.evaluation));
            }
            Some(c) if c.users == users => Some((Arc::clone(&c.matrix), c.generation)),
            _ => None,
        }
    };
    let tests = test_sets(state, &users, previous.as_ref()).await?;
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
    let (computed, matrix) = tokio::task::spawn_blocking(move || {
        compute(
            tests,
            models,
            population.as_ref(),
            previous.as_ref().map(|(m, _)| &**m),
        )
    })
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
        matrix,
    });
    Ok(evaluation)
}

/// The users' test sets: as the earlier matrix (computed at a generation) has them where
/// they did not change since, read from the store otherwise.
async fn test_sets(
    state: &AppState,
    users: &[UserId],
    previous: Option<&(Arc<CrossMatrix>, u64)>,
) -> Result<Vec<Vec<Demonstration>>, ApiError> {
    let known = previous.and_then(|(matrix, generation)| {
        let changed = state.cache.test_sets_changed_since(*generation)?;
        Some((matrix, changed))
    });
    let Some((matrix, changed)) = known else {
        // Reads at once, a share of the users each: decoding 200 users' rows is most of a
        // full evaluation's store time, and each read decodes on a connection (a thread, on
        // SQLite) of its own.
        let share = users.len().div_ceil(READS).max(1);
        let reads = users.chunks(share).map(|u| state.store.demonstrations(u));
        let read = futures_util::future::try_join_all(reads).await?;
        return Ok(read.into_iter().flatten().map(|(_, d)| d).collect());
    };
    let mut tests = matrix.tests().to_vec();
    let stale: Vec<UserId> = users
        .iter()
        .filter(|u| changed.contains(*u))
        .cloned()
        .collect();
    if !stale.is_empty() {
        for (user, demos) in state.store.demonstrations(&stale).await? {
            if let Some(i) = users.iter().position(|u| *u == user) {
                tests[i] = demos;
            }
        }
    }
    Ok(tests)
}

/// The evaluation, its matrix updated from `previous` (over the same users).
fn compute(
    tests: Vec<Vec<Demonstration>>,
    models: Vec<Option<Model>>,
    population: Option<&Model>,
    previous: Option<&CrossMatrix>,
) -> (Evaluation, Arc<CrossMatrix>) {
    let population = tests
        .iter()
        .map(|t| population.and_then(|p| test_accuracy(p, t)))
        .collect();
    let matrix = CrossMatrix::update(previous, tests, models);
    let (customized_mean, non_customized_mean) = customized_means(&matrix.matrix);
    let evaluation = Evaluation {
        users: Vec::new(),
        population,
        matrix: matrix.matrix.clone(),
        customized_mean,
        non_customized_mean,
    };
    (evaluation, Arc::new(matrix))
}

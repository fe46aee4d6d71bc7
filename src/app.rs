//! Wiring: opens the store, warms the serving cache, starts the worker and the HTTP server,
//! and shuts them down in order. `main` calls [`run`] with a bound listener; tests call it
//! with port 0 and their own shutdown token.

use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::auth::registry::{REFRESH_INTERVAL, TokenRegistry};
use crate::config::ServeArgs;
use crate::domain::timestamp::Timestamp;
use crate::http::auth::TokenRateLimit;
use crate::http::evaluation::EvaluationCache;
use crate::http::serve::{ConnectionLimits, default_max_connections, serve};
use crate::http::state::{AppState, HttpSettings, Services};
use crate::http::{EdgeSettings, Surface};
use crate::metrics::Metrics;
use crate::serving::cache::PolicyCache;
use crate::serving::decide::Decider;
use crate::serving::decision_id::DecisionKey;
use crate::serving::follow::Follower;
use crate::store::changes::CHANGES_KEPT;
use crate::store::open::{Engine, StoreSettings};
use crate::store::{ChangeSink, Store};
use crate::ui::UiSettings;
use crate::ui::session::{CookiePolicy, SessionKey};
use crate::worker::Worker;

/// Why the service could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// A setting is invalid.
    #[error("invalid setting: {0}")]
    Settings(String),
    /// The database could not be opened or migrated.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The server failed.
    #[error("server error: {0}")]
    Io(#[from] std::io::Error),
}

/// Runs the service on `listener` until `shutdown` is cancelled: stops accepting, finishes
/// in-flight requests, lets a running training finish, commits the pending writes.
pub async fn run(
    args: ServeArgs,
    listener: TcpListener,
    shutdown: CancellationToken,
) -> Result<(), AppError> {
    // Every setting is checked before the database is touched: a refused start leaves
    // nothing behind.
    let worker_settings = args.check().map_err(AppError::Settings)?;
    let decision_settings = args.decisions.settings().map_err(AppError::Settings)?;
    let metrics = Arc::new(Metrics::default());
    let cache = Arc::new(PolicyCache::default());
    let batch_metrics = Arc::clone(&metrics);
    let (store, writer_task) = crate::store::open::open(
        &StoreSettings {
            url: args.database_url.clone(),
            max_batch: args.write_batch_max,
            batch_wait: Duration::from_millis(args.write_batch_wait_ms),
            sqlite_readers: args.db_readers,
            pool_size: args.db_pool_size,
        },
        Arc::clone(&cache) as Arc<dyn ChangeSink>,
        Arc::new(move |n| batch_metrics.record_batch(n)),
    )
    .await?;
    let ready = store.readiness().await?;
    tracing::info!(database = ready.engine, database_version = %ready.version, "database ready");

    let secret = store.decision_secret().await?;
    let key = DecisionKey::new(&secret).map_err(AppError::Settings)?;
    let mut seed = [0u8; 8];
    getrandom::fill(&mut seed).map_err(|e| AppError::Settings(format!("no randomness: {e}")))?;
    let decider = Arc::new(Decider::new(
        Arc::clone(&cache),
        Arc::clone(&store),
        key,
        u64::from_le_bytes(seed),
        decision_settings,
    ));

    let tokens = Arc::new(TokenRegistry::new(
        args.listen.ip().is_loopback() || args.allow_anonymous,
    ));
    crate::auth::env_token::reconcile(store.as_ref(), args.admin_token.as_deref()).await?;
    tokens.refresh(store.as_ref()).await?;
    if tokens.is_open() {
        if args.listen.ip().is_loopback() {
            tracing::warn!("no API token exists: serving without authentication on loopback only");
        } else {
            tracing::warn!(
                "no API token exists: serving without authentication (--allow-anonymous)"
            );
        }
    } else if store
        .list_tokens()
        .await?
        .iter()
        .all(|t| t.revoked_at.is_some())
        && !args.listen.ip().is_loopback()
    {
        return Err(AppError::Settings(format!(
            "refusing to serve {} without API tokens: create one with `tactician token create --role admin`, set TACTICIAN_ADMIN_TOKEN, or pass --allow-anonymous",
            args.listen
        )));
    }

    let tracker = TaskTracker::new();
    if args.role != crate::config::ProcessRole::Worker {
        // Started before the cache is warmed, so nothing published meanwhile is missed.
        let follower = Follower::start(Arc::clone(&store), Arc::clone(&cache)).await?;
        tracker.spawn(follower.run(
            Duration::from_millis(args.poll_interval_ms),
            shutdown.clone(),
        ));
    }
    if let Some(p) = store.published_population().await? {
        cache.load_population(p);
    }
    tracker.spawn(warm(Arc::clone(&store), Arc::clone(&cache)));
    tracker.spawn(forget_erasures(
        Arc::clone(&store),
        crate::config::secs_as_millis(args.decision_ttl_secs),
        shutdown.clone(),
    ));
    decider.set_exploration_enabled(store.exploration_enabled().await?);
    tracker.spawn(refresh_shared_state(
        Arc::clone(&store),
        Arc::clone(&tokens),
        Arc::clone(&decider),
        shutdown.clone(),
    ));

    if args.role != crate::config::ProcessRole::Worker {
        // For the dashboard's pages, which a worker does not serve.
        tracker.spawn(sample_activity(Arc::clone(&metrics), shutdown.clone()));
    }

    let worker = Arc::new(Worker::new(
        Arc::clone(&store),
        worker_settings,
        Arc::clone(&metrics),
    )?);
    if args.role != crate::config::ProcessRole::Api {
        worker.spawn(&tracker, &shutdown);
    }
    let state = AppState::new(Services {
        store: Arc::clone(&store),
        decider,
        cache,
        metrics,
        worker_notify: Arc::clone(&worker.notify),
        settings: Arc::new(HttpSettings {
            decision_ttl_ms: crate::config::secs_as_millis(args.decision_ttl_secs),
        }),
        evaluation: Arc::new(EvaluationCache::default()),
        tokens,
        rate_limit: TokenRateLimit::new(args.rate_limit_per_second).map(Arc::new),
        ui: Arc::new(UiSettings {
            key: SessionKey::new(&secret).map_err(AppError::Settings)?,
            cookie: CookiePolicy {
                secure: !args.dashboard.ui_insecure_cookie,
                lifetime_secs: args.dashboard.ui_session_secs,
            },
            min_consistency: args.min_consistency,
            min_validation_accuracy: args.min_validation_accuracy,
            started_ms: Timestamp::unix_ms_now(),
        }),
    });
    let address = listener.local_addr()?;
    let surface = if args.role == crate::config::ProcessRole::Worker {
        Surface::Operations
    } else {
        Surface::Api
    };
    tracing::info!(%address, ?surface, "listening");
    let edge = EdgeSettings {
        request_timeout: Duration::from_secs(args.request_timeout_secs.max(1)),
        max_concurrent_requests: args.max_concurrent_requests,
        cors_allowed_origins: args.cors_allowed_origins.clone(),
    };
    let app = crate::http::router(state, &edge, surface);
    // The connections a request can use: SQLite's readers and its writer, or the pool.
    let database_connections = match Engine::of(&args.database_url) {
        Ok(Engine::Postgres) => args.db_pool_size as usize,
        _ => args.db_readers as usize + 1,
    };
    let limits = ConnectionLimits {
        header_read_timeout: Duration::from_secs(args.header_read_timeout_secs),
        keep_alive_timeout: Duration::from_secs(args.keep_alive_timeout_secs),
        max_connections: args.max_connections.map_or_else(
            || default_max_connections(database_connections),
            |n| usize::try_from(n).unwrap_or(usize::MAX),
        ),
    };
    tracing::info!(
        max_connections = limits.max_connections,
        "connection limits"
    );
    serve(listener, app, limits, shutdown.clone()).await;
    shutdown.cancel();
    tracker.close();
    tracker.wait().await;
    drop(worker);
    store.close().await;
    drop(store);
    // The writer commits what is queued and stops once the last store handle is gone.
    let _ = writer_task.await;
    tracing::info!("stopped");
    Ok(())
}

/// Deletes, once a minute until shutdown, the erasures older than the decision lifetime (no
/// decision id they could refuse is still valid) and the logged changes older than
/// [`CHANGES_KEPT`].
async fn forget_erasures(store: Arc<dyn Store>, ttl_ms: i64, shutdown: CancellationToken) {
    loop {
        let now = Timestamp::unix_ms_now();
        if let Err(e) = store.forget_erasures(now.saturating_sub(ttl_ms)).await {
            tracing::warn!(error = %e.chain(), "could not forget old erasures");
        }
        let kept = i64::try_from(CHANGES_KEPT.as_millis()).unwrap_or(i64::MAX);
        if let Err(e) = store.forget_changes(now.saturating_sub(kept)).await {
            tracing::warn!(error = %e.chain(), "could not forget old changes");
        }
        tokio::select! {
            () = shutdown.cancelled() => return,
            () = tokio::time::sleep(Duration::from_secs(60)) => {}
        }
    }
}

/// Follows what any process changes for all of them, every [`REFRESH_INTERVAL`] until
/// shutdown: the tokens (re-read when their version moves) and the exploration switch.
async fn refresh_shared_state(
    store: Arc<dyn Store>,
    tokens: Arc<TokenRegistry>,
    decider: Arc<Decider>,
    shutdown: CancellationToken,
) {
    loop {
        tokio::select! {
            () = shutdown.cancelled() => return,
            () = tokio::time::sleep(REFRESH_INTERVAL) => {}
        }
        if let Err(e) = tokens.refresh(store.as_ref()).await {
            tracing::warn!(error = %e, "could not refresh API tokens");
        }
        match store.exploration_enabled().await {
            Ok(enabled) => {
                if enabled != decider.exploration_enabled() {
                    tracing::info!(enabled, "exploration switched");
                }
                decider.set_exploration_enabled(enabled);
            }
            Err(e) => tracing::warn!(error = %e, "could not read the exploration switch"),
        }
    }
}

/// Loads every published model into memory, a page at a time, then marks the cache warm.
async fn warm(store: Arc<dyn Store>, cache: Arc<PolicyCache>) {
    const PAGE: u32 = 2000;
    let started = std::time::Instant::now();
    let mut after = None;
    let mut loaded = 0usize;
    loop {
        let page = match store.active_policies(after.as_ref(), PAGE).await {
            Ok(page) => page,
            Err(e) => {
                tracing::warn!(error = %e, "could not load models; they load on first use");
                return;
            }
        };
        let full = page.len() == PAGE as usize;
        loaded += page.len();
        after = page.last().map(|(u, _)| u.clone());
        for (user, policy) in page {
            cache.load(&user, policy);
        }
        if !full {
            break;
        }
    }
    cache.mark_warm();
    tracing::info!(
        models = loaded,
        duration_ms = started.elapsed().as_millis() as u64,
        "models loaded"
    );
}

/// Samples this process's counters once a minute (the first at once), for the dashboard's
/// decisions and feedback per minute.
async fn sample_activity(metrics: Arc<Metrics>, shutdown: CancellationToken) {
    let mut tick = tokio::time::interval(Duration::from_secs(60));
    loop {
        tokio::select! {
            () = shutdown.cancelled() => return,
            _ = tick.tick() => metrics.sample_activity(Timestamp::unix_ms_now()),
        }
    }
}

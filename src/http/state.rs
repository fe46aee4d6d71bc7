//! The state every handler shares: one value, built by the wiring (`crate::app`) and handed
//! to handlers through axum's `State`.

use std::sync::Arc;

use tokio::sync::Notify;

use super::auth::TokenRateLimit;
use super::evaluation::EvaluationCache;
use crate::auth::registry::TokenRegistry;
use crate::metrics::Metrics;
use crate::serving::cache::PolicyCache;
use crate::serving::decide::Decider;
use crate::store::Store;

/// Everything a handler can reach, passed through axum's `State`. One `Arc`, so the clone
/// every request and middleware makes is one atomic increment, not one per service.
#[derive(Clone)]
pub struct AppState(Arc<Services>);

impl AppState {
    /// The state of a server with these services.
    pub fn new(services: Services) -> Self {
        Self(Arc::new(services))
    }
}

impl std::ops::Deref for AppState {
    type Target = Services;
    fn deref(&self) -> &Services {
        &self.0
    }
}

/// The services behind [`AppState`].
pub struct Services {
    /// Durable storage.
    pub store: Arc<dyn Store>,
    /// The decision path.
    pub decider: Arc<Decider>,
    /// Published models in memory.
    pub cache: Arc<PolicyCache>,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    /// Wakes the retraining worker when feedback is stored.
    pub worker_notify: Arc<Notify>,
    /// Settings the handlers use.
    pub settings: Arc<HttpSettings>,
    /// The last evaluation matrix.
    pub evaluation: Arc<EvaluationCache>,
    /// Active API tokens.
    pub tokens: Arc<TokenRegistry>,
    /// Per-token rate limit, when configured.
    pub rate_limit: Option<Arc<TokenRateLimit>>,
    /// The dashboard's settings.
    pub ui: Arc<crate::ui::UiSettings>,
}

/// Settings the handlers use.
#[derive(Debug, Clone)]
pub struct HttpSettings {
    /// Lifetime of a decision id, ms.
    pub decision_ttl_ms: i64,
}

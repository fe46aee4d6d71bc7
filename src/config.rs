//! Settings of `tactician serve`: every one a flag and a `TACTICIAN_*` variable, with
//! defaults that work with zero set-up.

mod dashboard;
mod decisions;

use std::net::SocketAddr;
use std::time::Duration;

use clap::{Args, ValueEnum};

use crate::learn::gate::GateSettings;
use crate::learn::hyperparams::{HyperparamError, Hyperparams};
use crate::learn::learner::{LearnerName, parse_learners};
use crate::learn::selection::{SelectionMethod, SelectionSettings};
use crate::worker::{RetrainTiming, WorkerSettings};
pub use dashboard::DashboardArgs;
pub use decisions::DecisionArgs;

/// Which parts of the service this process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ProcessRole {
    /// The API and the retraining worker (the default; SQLite has one writer).
    All,
    /// Only the API.
    Api,
    /// Only the retraining worker.
    Worker,
}

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

/// `tactician serve` settings.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on; port 0 picks a free port (the bound address is logged).
    #[arg(long, env = "TACTICIAN_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Database URL: `sqlite://path` (the file is created) or `postgres://…` (TLS by its
    /// `sslmode`); migrated on start.
    #[arg(
        long,
        env = "TACTICIAN_DATABASE_URL",
        default_value = "sqlite://tactician.db"
    )]
    pub database_url: String,
    /// Which parts to run.
    #[arg(long, env = "TACTICIAN_ROLE", value_enum, default_value_t = ProcessRole::All)]
    pub role: ProcessRole,
    /// Log format.
    #[arg(long, env = "TACTICIAN_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,

    /// Gate step 1: feedback events needed.
    #[arg(long, env = "TACTICIAN_MIN_EVENTS", default_value_t = 20)]
    pub min_events: u64,
    /// Gate step 1: same-context pairs needed.
    #[arg(long, env = "TACTICIAN_MIN_PAIRS", default_value_t = 10)]
    pub min_pairs: u64,
    /// Gate step 2: consistency ratio needed to train.
    #[arg(long, env = "TACTICIAN_MIN_CONSISTENCY", default_value_t = 0.6)]
    pub min_consistency: f64,
    /// Gate step 3: candidate validation accuracy needed to publish.
    #[arg(long, env = "TACTICIAN_MIN_VALIDATION_ACCURACY", default_value_t = 0.7)]
    pub min_validation_accuracy: f64,
    /// Gate step 4: `snips` keeps a candidate whose off-policy interval lies below the
    /// published model's estimate from being published; `off` skips the step.
    #[arg(long, env = "TACTICIAN_PROMOTION_CHECK", value_enum, default_value_t = PromotionCheck::Snips)]
    pub promotion_check: PromotionCheck,
    /// Gate step 2's answer-bias check: `on` gates a user whose answers do not follow the
    /// action on randomized decisions (`docs/gate.md`); `off` skips it (the paper's gate).
    #[arg(long, env = "TACTICIAN_ANSWER_BIAS_CHECK", value_enum, default_value_t = Switch::On)]
    pub answer_bias_check: Switch,

    /// Candidate learners: a comma list of `paper`, `additive`, `grid`, or `all`.
    #[arg(long, env = "TACTICIAN_LEARNERS", default_value = "all", value_parser = learner_list)]
    pub learners: LearnerList,
    /// How candidates are scored: `cv` (K-fold cross-validation) or `split` (the paper's
    /// hash split).
    #[arg(long, env = "TACTICIAN_MODEL_SELECTION", default_value = "cv", value_parser = selection_method)]
    pub model_selection: SelectionMethod,
    /// Folds of the cross-validation (at least 2).
    #[arg(long, env = "TACTICIAN_CV_FOLDS", default_value_t = 5)]
    pub cv_folds: u32,
    /// Blend the population model into each personal model as a prior, as strongly as
    /// cross-validation says: `on` or `off`.
    #[arg(long, env = "TACTICIAN_POPULATION_PRIOR", value_enum, default_value_t = Switch::On)]
    pub population_prior: Switch,
    /// Events of the recent span trained and gated on when a user's tastes changed; 0 always
    /// uses the whole history.
    #[arg(long, env = "TACTICIAN_HISTORY_WINDOW", default_value_t = 200)]
    pub history_window: usize,
    /// Share of each user's feedback held out by the hash split: the validation set under
    /// `split`, the paper trainer's stop-rule set under `cv`.
    #[arg(long, env = "TACTICIAN_VALIDATION_FRACTION", default_value_t = 0.2)]
    pub validation_fraction: f64,
    /// Gradient-ascent learning rate.
    #[arg(long, env = "TACTICIAN_LEARNING_RATE", default_value_t = 0.1)]
    pub learning_rate: f64,
    /// Examples per training step.
    #[arg(long, env = "TACTICIAN_BATCH_SIZE", default_value_t = 32)]
    pub batch_size: u32,
    /// Most training steps.
    #[arg(long, env = "TACTICIAN_STEP_CAP", default_value_t = 20_000)]
    pub step_cap: u32,
    /// Stop rule: window of validation accuracies, and first step checked.
    #[arg(long, env = "TACTICIAN_STOP_WINDOW", default_value_t = 1000)]
    pub stop_window: u32,
    /// Stop rule: their standard deviation must be below this.
    #[arg(long, env = "TACTICIAN_STOP_SD", default_value_t = 0.01)]
    pub stop_sd: f64,
    /// Stop rule: validation accuracy needed.
    #[arg(
        long,
        env = "TACTICIAN_STOP_MIN_VALIDATION_ACCURACY",
        default_value_t = 0.8
    )]
    pub stop_min_validation_accuracy: f64,
    /// Base seed of every training.
    #[arg(long, env = "TACTICIAN_TRAINING_SEED", default_value_t = 0)]
    pub training_seed: u64,

    /// Retrain this long after a user's last feedback, ms.
    #[arg(long, env = "TACTICIAN_RETRAIN_DEBOUNCE_MS", default_value_t = 250)]
    pub retrain_debounce_ms: u64,
    /// Retrain at most this long after a user's first unprocessed feedback, ms.
    #[arg(long, env = "TACTICIAN_RETRAIN_MAX_DELAY_MS", default_value_t = 5000)]
    pub retrain_max_delay_ms: u64,
    /// Trainings run at once.
    #[arg(long, env = "TACTICIAN_TRAINING_THREADS", default_value_t = 1)]
    pub training_threads: usize,
    /// Shortest time between population-model retrains, s.
    #[arg(long, env = "TACTICIAN_POPULATION_INTERVAL_SECS", default_value_t = 60)]
    pub population_interval_secs: u64,
    /// Most events in the population model's training sample.
    #[arg(
        long,
        env = "TACTICIAN_POPULATION_MAX_EVENTS",
        default_value_t = 50_000
    )]
    pub population_max_events: usize,

    /// Lifetime of a decision id, s (at least 1).
    #[arg(
        long,
        env = "TACTICIAN_DECISION_TTL_SECS",
        default_value_t = 86_400,
        value_parser = clap::value_parser!(u64).range(1..)
    )]
    pub decision_ttl_secs: u64,
    /// Longest time a request may take before it is answered 503, s.
    #[arg(long, env = "TACTICIAN_REQUEST_TIMEOUT_SECS", default_value_t = 10)]
    pub request_timeout_secs: u64,
    /// Most write requests committed in one transaction.
    #[arg(long, env = "TACTICIAN_WRITE_BATCH_MAX", default_value_t = 512)]
    pub write_batch_max: usize,
    /// Longest a group commit waits for more writes while they keep arriving, ms, at most
    /// 1 000 (0: commit as soon as the writer is free).
    #[arg(
        long,
        env = "TACTICIAN_WRITE_BATCH_WAIT_MS",
        default_value_t = 10,
        value_parser = clap::value_parser!(u64).range(0..=1000)
    )]
    pub write_batch_wait_ms: u64,
    /// Longest from a request's first byte to the end of its head, s; a connection that
    /// takes longer is closed.
    #[arg(long, env = "TACTICIAN_HEADER_READ_TIMEOUT_SECS", default_value_t = 10,
        value_parser = clap::value_parser!(u64).range(1..))]
    pub header_read_timeout_secs: u64,
    /// Longest a kept-alive connection waits for its next request, s.
    #[arg(long, env = "TACTICIAN_KEEP_ALIVE_TIMEOUT_SECS", default_value_t = 60,
        value_parser = clap::value_parser!(u64).range(1..))]
    pub keep_alive_timeout_secs: u64,
    /// Most connections open at once; one more is closed at once (default: the process's
    /// file limit less 64 for the database and logs).
    #[arg(long, env = "TACTICIAN_MAX_CONNECTIONS",
        value_parser = clap::value_parser!(u64).range(1..))]
    pub max_connections: Option<u64>,
    /// Requests handled at once; beyond this they are answered 503 at once (load shedding).
    #[arg(long, env = "TACTICIAN_MAX_CONCURRENT_REQUESTS", default_value_t = 512)]
    pub max_concurrent_requests: usize,
    /// Requests per second allowed to each token (0: no limit).
    #[arg(long, env = "TACTICIAN_RATE_LIMIT_PER_SECOND", default_value_t = 0)]
    pub rate_limit_per_second: u32,
    /// Origins allowed by CORS, comma-separated (none by default).
    #[arg(long, env = "TACTICIAN_CORS_ALLOWED_ORIGINS", value_delimiter = ',')]
    pub cors_allowed_origins: Vec<String>,
    /// Serve without tokens on a non-loopback address while no token exists.
    #[arg(long, env = "TACTICIAN_ALLOW_ANONYMOUS")]
    pub allow_anonymous: bool,
    /// An admin token for containers (at least 16 visible ASCII characters); its hash is
    /// stored at start, and a start without it revokes it.
    #[arg(long, env = "TACTICIAN_ADMIN_TOKEN", hide_env_values = true)]
    pub admin_token: Option<String>,
    /// How often an API process polls the database for models published, and users erased,
    /// by other processes, ms (PostgreSQL also notifies it sooner).
    #[arg(long, env = "TACTICIAN_POLL_INTERVAL_MS", default_value_t = 250,
        value_parser = clap::value_parser!(u64).range(10..=60_000))]
    pub poll_interval_ms: u64,
    /// How long a worker's claim on a user's retrain (or the population model's) lasts
    /// unless renewed, s: a worker that dies holds its users this long.
    #[arg(long, env = "TACTICIAN_LEASE_SECS", default_value_t = 30,
        value_parser = clap::value_parser!(u64).range(2..=3600))]
    pub lease_secs: u64,
    /// Reader connections to a SQLite database.
    #[arg(long, env = "TACTICIAN_DB_READERS", default_value_t = 4)]
    pub db_readers: u32,
    /// Connections to a PostgreSQL database, per process (at least 2: the feedback writer
    /// holds one while it commits).
    #[arg(long, env = "TACTICIAN_DB_POOL_SIZE", default_value_t = 10,
        value_parser = clap::value_parser!(u32).range(2..=1000))]
    pub db_pool_size: u32,

    /// Exploration and the safety envelope.
    #[command(flatten)]
    pub decisions: DecisionArgs,

    /// The dashboard's sessions.
    #[command(flatten)]
    pub dashboard: DashboardArgs,
}

impl ServeArgs {
    /// Defaults for everything, as with no flags or variables; for tests and embedding.
    pub fn defaults() -> Self {
        // Parsing no arguments cannot fail: every field has a default.
        Self::parse_from(["tactician"]).unwrap_or_else(|e| panic!("defaults: {e}"))
    }

    /// The settings `args` (a command line without the subcommand) give.
    pub fn parse_from<I, T>(args: I) -> Result<Self, clap::Error>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        use clap::Parser;
        #[derive(Parser)]
        struct Wrapper {
            #[command(flatten)]
            args: ServeArgs,
        }
        Wrapper::try_parse_from(args).map(|w| w.args)
    }

    /// The gate thresholds.
    pub fn gate(&self) -> GateSettings {
        GateSettings {
            min_events: self.min_events,
            min_pairs: self.min_pairs,
            min_consistency: self.min_consistency,
            min_validation_accuracy: self.min_validation_accuracy,
            promotion_check: self.promotion_check == PromotionCheck::Snips,
            answer_bias_check: self.answer_bias_check == Switch::On,
        }
    }

    /// Checks every setting that clap's parsers cannot (or that a caller building the
    /// settings in code may have set), and returns the worker's.
    pub fn check(&self) -> Result<WorkerSettings, String> {
        if self.decision_ttl_secs == 0 {
            return Err("--decision-ttl-secs must be at least 1".into());
        }
        if self.header_read_timeout_secs == 0 || self.keep_alive_timeout_secs == 0 {
            return Err(
                "--header-read-timeout-secs and --keep-alive-timeout-secs must be at least 1"
                    .into(),
            );
        }
        if self.max_connections == Some(0) {
            return Err("--max-connections must be at least 1".into());
        }
        if let Some(secret) = &self.admin_token {
            crate::auth::env_token::check(secret)?;
        }
        self.decisions.settings()?;
        self.worker().map_err(|e| e.to_string())
    }

    /// The worker's settings, with the trainer's checked once.
    pub fn worker(&self) -> Result<WorkerSettings, HyperparamError> {
        let hyperparams = Hyperparams {
            learning_rate: self.learning_rate,
            batch_size: self.batch_size,
            step_cap: self.step_cap,
            stop_window: self.stop_window,
            stop_sd: self.stop_sd,
            stop_min_validation_accuracy: self.stop_min_validation_accuracy,
            ..Hyperparams::default()
        }
        .validate()?;
        if !(0.0..1.0).contains(&self.validation_fraction) || self.validation_fraction == 0.0 {
            return Err(HyperparamError {
                name: "validation_fraction",
                rule: "must be above 0 and below 1",
                value: self.validation_fraction,
            });
        }
        if self.cv_folds < 2 {
            return Err(HyperparamError {
                name: "cv_folds",
                rule: "must be at least 2",
                value: f64::from(self.cv_folds),
            });
        }
        let selection = SelectionSettings {
            learners: self.learners.0.clone(),
            method: self.model_selection,
            folds: self.cv_folds,
            validation_fraction: self.validation_fraction,
            hyperparams,
            population_prior: self.population_prior == Switch::On,
            ensemble_members: self.decisions.ensemble_members(),
        };
        Ok(WorkerSettings {
            timing: RetrainTiming {
                debounce_ms: millis(self.retrain_debounce_ms),
                max_delay_ms: millis(self.retrain_max_delay_ms),
            },
            gate: self.gate(),
            selection,
            history_window: self.history_window,
            seed: self.training_seed,
            training_threads: self.training_threads.max(1),
            // Only where training shares the machine's CPUs with request threads.
            training_nice: if self.role == ProcessRole::All {
                crate::worker::TRAINING_NICE
            } else {
                0
            },
            spare_loop: self.role == ProcessRole::Worker,
            population_interval_ms: secs_as_millis(self.population_interval_secs),
            population_max_events: self.population_max_events.max(1),
            poll_interval: Duration::from_secs(1),
            lease: Duration::from_secs(self.lease_secs),
        })
    }
}

/// Gate step 4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PromotionCheck {
    /// Compare the candidate's SNIPS interval with the published model's estimate.
    Snips,
    /// Skip the step (the paper's gate).
    Off,
}

/// A setting that is on or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Switch {
    /// On.
    On,
    /// Off.
    Off,
}

/// The candidate learners of `--learners`, at least one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LearnerList(pub Vec<LearnerName>);

fn learner_list(text: &str) -> Result<LearnerList, String> {
    parse_learners(text).map(LearnerList)
}

fn selection_method(text: &str) -> Result<SelectionMethod, String> {
    text.parse()
}

/// A setting in ms as the store's and worker's clocks count (i64), saturating: an absurdly
/// large value means "never", not a negative duration.
fn millis(ms: u64) -> i64 {
    i64::try_from(ms).unwrap_or(i64::MAX)
}

/// A setting in seconds, in ms and saturating as `millis` gives them.
pub fn secs_as_millis(secs: u64) -> i64 {
    millis(secs.saturating_mul(1000))
}

#[cfg(test)]
mod tests;

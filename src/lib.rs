//! Tactician learns each in-vehicle user's personal tactic for discretionary lane-change
//! initiation from yes/no feedback (an offline two-armed contextual bandit per user).
//!
//! Layout:
//! - [`domain`]: the decision space (context features, arms, rewards) and the value types
//!   every layer shares (ids, timestamps, policy source, token role).
//! - [`learn`]: the pure learning core: policy network, trainer, consistency ratio, gate,
//!   evaluation. No I/O, no async.
//! - [`sim`]: simulated subjects and the replay of the paper's experiment.
//! - [`store`]: durable state by capability behind role traits; [`store::sqlite`] is the
//!   embedded implementation with its group-commit writer.
//! - [`serving`]: the decision path: published policies in memory, decision ids, choosing
//!   an arm.
//! - [`worker`]: the background retraining worker: schedule, training threads, the gate
//!   run, the population model.
//! - [`http`]: routes, middleware, errors, extractors, request parsing and the handlers.
//! - [`ui`]: the dashboard's pages under `/ui`, rendered on the server from the same reads.
//! - [`auth`]: what each token role may call, token secrets, the token registry.
//! - [`metrics`]: the Prometheus metrics.
//! - [`config`]: the settings of `tactician serve` and the process role.
//! - [`app`]: the wiring: opens the store, starts the worker and the server, stops them.
//! - [`cli`]: the other commands (reproduce, token, backup, healthcheck).

#![forbid(unsafe_code)]

pub mod app;
pub mod auth;
pub mod cli;
pub mod config;
pub mod domain;
pub mod http;
pub mod learn;
pub mod metrics;
pub mod serving;
pub mod sim;
pub mod store;
pub mod ui;
pub mod worker;

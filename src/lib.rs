//! Tactician learns each in-vehicle user's personal tactic for discretionary lane-change
//! initiation from yes/no feedback (an offline two-armed contextual bandit per user).
//!
//! Layout:
//! - [`domain`]: the decision space (context features, arms, rewards), in one place.
//! - [`learn`]: the pure learning core: policy network, trainer, consistency ratio, gate,
//!   evaluation. No I/O, no async.
//! - [`sim`]: simulated subjects and the replay of the paper's experiment.
//! - [`cli`]: the command line.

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
pub mod worker;

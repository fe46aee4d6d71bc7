//! Integration tests: the real server on 127.0.0.1:0, a real SQLite file in a temp dir (or a
//! PostgreSQL database of the test's own, `postgres.rs`), real HTTP. One binary, so it links
//! once.

#![expect(
    clippy::unwrap_used,
    reason = "test helpers panic on a broken fixture, which is the failure"
)]

mod auth;
mod auth_state;
mod backup;
mod bad_input;
mod commands;
mod concurrency;
mod connections;
mod cors;
mod crash;
mod dashboard;
mod decisions;
mod deploy;
mod docs;
mod erasure;
mod exploration;
mod faults;
mod feedback;
mod fuzz_parsers;
mod helpers;
mod input_holes;
mod learners;
mod learning_loop;
mod load_shedding;
mod openapi;
mod persistence;
mod postgres;
mod process;
mod rate_limits;
mod replicas;
mod reproduce;
mod slow_clients;
mod timeouts;
mod tls;

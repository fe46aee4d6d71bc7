//! Integration tests: the real server on 127.0.0.1:0, a real SQLite file in a temp dir, real
//! HTTP. One binary, so it links once.

#![expect(
    clippy::unwrap_used,
    reason = "test helpers panic on a broken fixture, which is the failure"
)]

mod auth;
mod bad_input;
mod concurrency;
mod decisions;
mod docs;
mod erasure;
mod feedback;
mod helpers;
mod learning_loop;
mod openapi;
mod persistence;

//! Simulated subjects and the replay of the paper's experiment (`tactician reproduce`).
//!
//! - [`subjects`]: subjects with a personal acceptance rule and a feedback-noise model, and
//!   the paper's protocol (feedback session, designated test set).
//! - [`reproduce`]: runs the protocol over many seeds through the real gate and trainer.

pub mod reproduce;
pub mod subjects;

//! The decision space: what a traffic context is, which arms exist, what a reward is.
//!
//! Everything that knows the features of a lane-change decision lives here, so adding a
//! feature (the user car's own speed, say) is a change to [`context`] alone.

pub mod action;
pub mod context;
pub mod ids;
pub mod openapi;
pub mod timestamp;

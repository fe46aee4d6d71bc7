//! The decision space and the value types every layer shares.
//!
//! - [`context`], [`action`]: what a traffic context is, which arms exist, what a reward is.
//!   Everything that knows the features of a lane-change decision lives here, so adding a
//!   feature (the user car's own speed, say) is a change to [`context`] alone.
//! - [`ids`], [`timestamp`]: user, event and token ids; RFC 3339 times.
//! - [`policy_source`]: which policy chose a decision; [`role`]: what a token grants;
//!   [`token_name`]: a token's label.
//! - [`openapi`]: the schema pieces these types share in the OpenAPI document.

pub mod action;
pub mod context;
pub mod ids;
pub mod openapi;
pub mod policy_source;
pub mod role;
pub mod timestamp;
pub mod token_name;

//! Access control: roles, who may call what, and bearer tokens.
//!
//! - [`token`]: the token format, secret generation, hashing, constant-time checks.
//! - [`registry`]: the tokens in memory, refreshed when any process changes them.
//! - [`env_token`]: the admin token `TACTICIAN_ADMIN_TOKEN` gives a container.
//!
//! | role | may |
//! |---|---|
//! | `fleet` | decisions for any user, the batch endpoint |
//! | `hmi` | for its one user: feedback, demonstrations, decisions, `GET …/model` |
//! | `dashboard` | read: models, versions, users, population, evaluation, metrics |
//! | `admin` | everything, erasure, tokens |

pub mod env_token;
pub mod registry;
pub mod token;

use compact_str::CompactString;

use crate::domain::ids::UserId;
use crate::domain::role::Role;

/// Who is calling.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Principal {
    /// No token exists and the server listens on loopback only (or anonymous access was
    /// allowed explicitly): every operation is allowed.
    Anonymous,
    /// A valid token.
    Token {
        /// Its id, which keys the rate limiter. Held inline (ids are 12 characters, the
        /// environment's admin token's 9): an `Arc` shared by every request on the token made
        /// each one write the count's cache line, from both request threads.
        id: CompactString,
        /// Its role.
        role: Role,
        /// The user an `hmi` token is bound to.
        user: Option<UserId>,
    },
}

/// What an operation needs; borrows the route's user id from the request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Permission<'a> {
    /// No token needed.
    Public,
    /// A decision for this user.
    Decide(&'a str),
    /// The batch endpoint.
    DecideBatch,
    /// Writing feedback or demonstrations for this user.
    WriteUser(&'a str),
    /// Reading this user's model state.
    ReadUserModel(&'a str),
    /// Any other dashboard read.
    Read,
    /// Erasure and tokens.
    Admin,
}

impl Principal {
    /// Whether this caller may do what `needed` describes.
    pub fn may(&self, needed: &Permission<'_>) -> bool {
        let (role, bound) = match self {
            Self::Anonymous => return true,
            Self::Token { role, user, .. } => (*role, user.as_ref()),
        };
        match (role, needed) {
            (_, Permission::Public) | (Role::Admin, _) => true,
            (Role::Fleet, Permission::Decide(_) | Permission::DecideBatch) => true,
            (
                Role::Hmi,
                Permission::Decide(u) | Permission::WriteUser(u) | Permission::ReadUserModel(u),
            ) => bound.is_some_and(|b| b.as_str() == *u),
            (Role::Dashboard, Permission::ReadUserModel(_) | Permission::Read) => true,
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn token(role: Role, user: Option<&str>) -> Principal {
        Principal::Token {
            id: "t".into(),
            role,
            user: user.map(|u| UserId::parse(u).unwrap()),
        }
    }

    #[test]
    fn an_hmi_token_reaches_only_its_own_user() {
        let (a, b) = ("a", "b");
        let hmi = token(Role::Hmi, Some("a"));
        assert!(hmi.may(&Permission::WriteUser(a)));
        assert!(hmi.may(&Permission::ReadUserModel(a)));
        assert!(hmi.may(&Permission::Decide(a)));
        assert!(!hmi.may(&Permission::WriteUser(b)));
        assert!(!hmi.may(&Permission::ReadUserModel(b)));
        assert!(!hmi.may(&Permission::DecideBatch));
        assert!(!hmi.may(&Permission::Read));
    }

    #[test]
    fn roles_follow_the_table() {
        let u = "u";
        let fleet = token(Role::Fleet, None);
        let dash = token(Role::Dashboard, None);
        assert!(fleet.may(&Permission::Decide(u)) && fleet.may(&Permission::DecideBatch));
        assert!(!fleet.may(&Permission::WriteUser(u)) && !fleet.may(&Permission::Read));
        assert!(dash.may(&Permission::Read) && dash.may(&Permission::ReadUserModel(u)));
        assert!(!dash.may(&Permission::Decide(u)) && !dash.may(&Permission::Admin));
        assert!(token(Role::Admin, None).may(&Permission::Admin));
        assert!(!fleet.may(&Permission::Admin));
        assert!(Principal::Anonymous.may(&Permission::Admin));
    }
}

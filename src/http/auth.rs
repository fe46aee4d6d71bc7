//! Authentication and authorisation in front of the handlers: who is calling (a bearer token,
//! or anonymous while no token exists on loopback), whether their role may call this route,
//! and the per-token rate limit.

use std::num::NonZeroU32;

use axum::extract::Request;
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::response::Response;
use compact_str::CompactString;
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};

use super::error::problem_response;
use super::extract::user_segment;
use super::state::AppState;
use crate::auth::{Permission, Principal};
use crate::domain::ids::UserId;

/// Requests per second allowed to each token, with a burst of the same size.
pub struct TokenRateLimit {
    limiter: DefaultKeyedRateLimiter<CompactString>,
}

impl TokenRateLimit {
    /// `per_second` requests a second per token; `None` when 0 (off).
    pub fn new(per_second: u32) -> Option<Self> {
        let rate = NonZeroU32::new(per_second)?;
        Some(Self {
            limiter: RateLimiter::keyed(Quota::per_second(rate)),
        })
    }

    fn check(&self, key: &CompactString) -> bool {
        self.limiter.check_key(key).is_ok()
    }
}

/// What `method route` needs, with the route's `{user_id}` when it has a valid one.
pub fn permission<'a>(method: &Method, route: &str, user: Option<&'a str>) -> Permission<'a> {
    let user_or_deny = |f: fn(&'a str) -> Permission<'a>| user.map_or(Permission::Admin, f);
    match (method.as_str(), route) {
        (_, "/healthz" | "/readyz" | "/openapi.json") => Permission::Public,
        // The dashboard checks its own sessions (crate::ui::session).
        (_, r) if r == "/ui" || r.starts_with("/ui/") => Permission::Public,
        ("POST", "/v1/users/{user_id}/decisions") => user_or_deny(Permission::Decide),
        ("POST", "/v1/decisions/batch") => Permission::DecideBatch,
        ("POST", "/v1/users/{user_id}/feedback" | "/v1/users/{user_id}/demonstrations") => {
            user_or_deny(Permission::WriteUser)
        }
        ("GET", "/v1/users/{user_id}/model") => user_or_deny(Permission::ReadUserModel),
        ("GET", "/v1/users/{user_id}/model/versions" | "/v1/users" | "/v1/population/model")
        | ("GET", "/v1/evaluation" | "/metrics" | "/v1/exploration") => Permission::Read,
        _ => Permission::Admin,
    }
}

fn unauthorized(detail: String) -> Response {
    let mut r = problem_response(StatusCode::UNAUTHORIZED, detail, None);
    r.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    r
}

/// Lets the request through, or answers `401`, `403` or `429`. Runs after routing (see
/// [`super::edge::Edge`]), so it knows the route template.
pub fn admit(state: &AppState, route: &str, request: &Request) -> Result<(), Response> {
    let segment = if route.contains("{user_id}") {
        user_segment(request.uri().path())
    } else {
        None
    };
    let user = segment.as_deref().filter(|u| UserId::check(u).is_ok());
    let needed = permission(request.method(), route, user);
    if needed == Permission::Public {
        return Ok(());
    }
    let header = request
        .headers()
        .get(header::AUTHORIZATION)
        .map(|v| v.to_str().unwrap_or("\u{0}"));
    let principal = state
        .tokens
        .authenticate(header)
        .map_err(|e| unauthorized(e.to_string()))?;
    if !principal.may(&needed) {
        let detail = match &principal {
            Principal::Token { role, .. } => format!(
                "a {} token may not call {} {route}",
                role.as_str(),
                request.method()
            ),
            Principal::Anonymous => "not allowed".to_string(),
        };
        return Err(problem_response(StatusCode::FORBIDDEN, detail, None));
    }
    if let (Some(limit), Principal::Token { id, .. }) = (&state.rate_limit, &principal)
        && !limit.check(id)
    {
        let mut r = problem_response(
            StatusCode::TOO_MANY_REQUESTS,
            "this token's request rate is over its limit; retry shortly".into(),
            None,
        );
        r.headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        return Err(r);
    }
    Ok(())
}

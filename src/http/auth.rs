//! Authentication and authorisation in front of the handlers: who is calling (a bearer token,
//! or anonymous while no token exists on loopback), whether their role may call this route,
//! and the per-token rate limit.

use std::collections::HashMap;
use std::num::NonZeroU32;

use axum::RequestPartsExt;
use axum::extract::{MatchedPath, Path, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::Response;
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};

use super::error::problem_response;
use crate::app::AppState;
use crate::auth::{Permission, Principal};
use crate::domain::ids::UserId;

/// Requests per second allowed to each token, with a burst of the same size.
pub struct TokenRateLimit {
    limiter: DefaultKeyedRateLimiter<String>,
}

impl TokenRateLimit {
    /// `per_second` requests a second per token; `None` when 0 (off).
    pub fn new(per_second: u32) -> Option<Self> {
        let rate = NonZeroU32::new(per_second)?;
        Some(Self {
            limiter: RateLimiter::keyed(Quota::per_second(rate)),
        })
    }

    fn check(&self, key: &str) -> bool {
        self.limiter.check_key(&key.to_string()).is_ok()
    }
}

/// What `method route` needs, with the route's `{user_id}` when it has one.
pub fn permission(method: &Method, route: &str, user: Option<UserId>) -> Permission {
    let user_or_deny = |f: fn(UserId) -> Permission| user.clone().map_or(Permission::Admin, f);
    match (method.as_str(), route) {
        (_, "/healthz" | "/readyz" | "/openapi.json") => Permission::Public,
        ("POST", "/v1/users/{user_id}/decisions") => user_or_deny(Permission::Decide),
        ("POST", "/v1/decisions/batch") => Permission::DecideBatch,
        ("POST", "/v1/users/{user_id}/feedback" | "/v1/users/{user_id}/demonstrations") => {
            user_or_deny(Permission::WriteUser)
        }
        ("GET", "/v1/users/{user_id}/model") => user_or_deny(Permission::ReadUserModel),
        ("GET", "/v1/users/{user_id}/model/versions" | "/v1/users" | "/v1/population/model")
        | ("GET", "/v1/evaluation" | "/metrics") => Permission::Read,
        _ => Permission::Admin,
    }
}

fn unauthorized(detail: String) -> Response {
    let mut r = problem_response(StatusCode::UNAUTHORIZED, detail, None);
    r.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    r
}

/// The middleware; runs after routing so it knows the route template.
pub async fn authorize(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let (mut parts, body) = request.into_parts();
    let route = parts
        .extensions
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_default();
    // The user is the fourth path segment of every `{user_id}` route; ids need no
    // percent-encoding, so only an encoded segment takes the (allocating) extractor.
    let user = if route.contains("{user_id}") {
        let raw = parts.uri.path().split('/').nth(3).unwrap_or("");
        if raw.contains('%') {
            parts
                .extract::<Path<HashMap<String, String>>>()
                .await
                .ok()
                .and_then(|p| p.get("user_id").and_then(|u| UserId::parse(u).ok()))
        } else {
            UserId::parse(raw).ok()
        }
    } else {
        None
    };
    let needed = permission(&parts.method, &route, user);
    if needed != Permission::Public {
        let header = parts
            .headers
            .get(header::AUTHORIZATION)
            .map(|v| v.to_str().unwrap_or("\u{0}"));
        let principal = match state.tokens.authenticate(header) {
            Ok(p) => p,
            Err(e) => return unauthorized(e.to_string()),
        };
        if !principal.may(&needed) {
            let detail = match &principal {
                Principal::Token { role, .. } => format!(
                    "a {} token may not call {} {route}",
                    role.as_str(),
                    parts.method
                ),
                Principal::Anonymous => "not allowed".to_string(),
            };
            return problem_response(StatusCode::FORBIDDEN, detail, None);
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
            return r;
        }
        parts.extensions.insert(principal);
    }
    next.run(Request::from_parts(parts, body)).await
}

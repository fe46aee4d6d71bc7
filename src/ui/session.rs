//! Dashboard sessions: a cookie that names the token it was opened with and when it ends,
//! signed with a key derived from the database's secret, so that every replica of a
//! deployment accepts it. Nothing is stored per session: each page checks the cookie's
//! signature and expiry, then asks the token registry whether that token is still active
//! with a role that may read, so revoking the token ends its sessions within the registry's
//! refresh (a quarter of a second).

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Redirect, Response};
use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::http::state::AppState;

/// The cookie's name.
pub const COOKIE: &str = "tactician_session";

/// What the key is derived for: a session key never checks a decision id, nor the reverse.
const PURPOSE: &[u8] = b"tactician dashboard session v1";

/// Signs and checks session cookies.
#[derive(Clone)]
pub struct SessionKey {
    mac: Hmac<Sha256>,
}

impl SessionKey {
    /// The key of the database's `secret`.
    pub fn new(secret: &[u8]) -> Result<Self, String> {
        let mut derive = <Hmac<Sha256> as KeyInit>::new_from_slice(secret)
            .map_err(|e| format!("session secret unusable: {e}"))?;
        derive.update(PURPOSE);
        let key = derive.finalize().into_bytes();
        let mac = <Hmac<Sha256> as KeyInit>::new_from_slice(&key)
            .map_err(|e| format!("session key unusable: {e}"))?;
        Ok(Self { mac })
    }

    fn tag(&self, claims: &str) -> Vec<u8> {
        let mut mac = self.mac.clone();
        mac.update(claims.as_bytes());
        mac.finalize().into_bytes().to_vec()
    }

    /// The cookie value of a session on token `token_id` until `expires_ms`.
    pub fn issue(&self, token_id: &str, expires_ms: i64) -> String {
        let claims = format!("{token_id}.{expires_ms}");
        let tag = URL_SAFE_NO_PAD.encode(self.tag(&claims));
        format!("{claims}.{tag}")
    }

    /// The token a cookie value names, when this key signed it and it has not expired at
    /// `now_ms`.
    pub fn verify(&self, value: &str, now_ms: i64) -> Option<String> {
        let (claims, tag) = value.rsplit_once('.')?;
        let tag = URL_SAFE_NO_PAD.decode(tag).ok()?;
        let mut mac = self.mac.clone();
        mac.update(claims.as_bytes());
        mac.verify_slice(&tag).ok()?;
        let (token_id, expires) = claims.rsplit_once('.')?;
        let expires: i64 = expires.parse().ok()?;
        (now_ms < expires && !token_id.is_empty()).then(|| token_id.to_string())
    }
}

/// How session cookies are set.
#[derive(Debug, Clone, Copy)]
pub struct CookiePolicy {
    /// `Secure`: sent over HTTPS only (off with `--ui-insecure-cookie`).
    pub secure: bool,
    /// Lifetime, seconds (`--ui-session-secs`).
    pub lifetime_secs: u64,
}

impl CookiePolicy {
    /// The `Set-Cookie` value that opens a session with `value`.
    pub fn open(&self, value: &str) -> HeaderValue {
        self.header(value, self.lifetime_secs)
    }

    /// The `Set-Cookie` value that removes the session cookie.
    pub fn clear(&self) -> HeaderValue {
        self.header("", 0)
    }

    fn header(&self, value: &str, max_age: u64) -> HeaderValue {
        let secure = if self.secure { "; Secure" } else { "" };
        let text = format!(
            "{COOKIE}={value}; Path=/ui; Max-Age={max_age}; HttpOnly; SameSite=Strict{secure}"
        );
        // The value is base64url, digits, dots and a token id: always a valid header.
        HeaderValue::from_str(&text).unwrap_or_else(|_| HeaderValue::from_static(""))
    }
}

/// The session cookie's value in a request's `Cookie` headers.
pub fn cookie_value(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|pair| {
            let (name, value) = pair.trim().split_once('=')?;
            (name == COOKIE).then_some(value)
        })
}

/// Who is looking at a page.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Viewer {
    /// The server runs without authentication (no token ever created, on loopback or with
    /// `--allow-anonymous`): the pages are open, as the API is.
    Open,
    /// A session on an active `dashboard` or `admin` token.
    Token {
        /// The token's id.
        id: String,
        /// Its role.
        role: Role,
    },
}

/// Whether a role may open the dashboard.
pub fn may_read(role: Role) -> bool {
    matches!(role, Role::Dashboard | Role::Admin)
}

impl Viewer {
    /// The viewer of a request with these headers, if it may see the pages.
    pub fn of(state: &AppState, headers: &HeaderMap) -> Option<Self> {
        if state.tokens.is_open() {
            return Some(Self::Open);
        }
        let id = state
            .ui
            .key
            .verify(cookie_value(headers)?, Timestamp::unix_ms_now())?;
        let role = state.tokens.active_role(&id).filter(|r| may_read(*r))?;
        Some(Self::Token { id, role })
    }
}

/// A page without a session answers `303 See Other` to the login form.
impl FromRequestParts<AppState> for Viewer {
    type Rejection = Response;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, Response> {
        Self::of(state, &parts.headers)
            .ok_or_else(|| super::layout::secured(Redirect::to("/ui/login").into_response()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cookie_names_its_token_until_it_expires() {
        let key = SessionKey::new(&[7; 32]).unwrap();
        let value = key.issue("0123456789ab", 1_000);
        assert_eq!(key.verify(&value, 999).as_deref(), Some("0123456789ab"));
        assert_eq!(key.verify(&value, 1_000), None, "expired");
        let other = SessionKey::new(&[8; 32]).unwrap();
        assert_eq!(other.verify(&value, 0), None, "another database's key");
    }

    #[test]
    fn a_changed_cookie_is_refused() {
        let key = SessionKey::new(&[7; 32]).unwrap();
        let value = key.issue("0123456789ab", 1_000);
        let (claims, tag) = value.rsplit_once('.').unwrap();
        for forged in [
            format!("{}.{tag}", claims.replace("1000", "9999")),
            format!("{}.{tag}", claims.replace("0123", "4567")),
            format!("{claims}.{}", &tag[1..]),
            claims.to_string(),
            String::new(),
            "..".to_string(),
        ] {
            assert_eq!(key.verify(&forged, 0), None, "{forged}");
        }
    }

    #[test]
    fn the_cookie_is_found_among_others() {
        let mut headers = HeaderMap::new();
        headers.append(header::COOKIE, HeaderValue::from_static("a=1; b=2"));
        headers.append(
            header::COOKIE,
            HeaderValue::from_static("x=y; tactician_session=abc.1.t"),
        );
        assert_eq!(cookie_value(&headers), Some("abc.1.t"));
        assert_eq!(cookie_value(&HeaderMap::new()), None);
    }

    #[test]
    fn the_cookie_is_http_only_strict_and_scoped_to_the_pages() {
        let policy = CookiePolicy {
            secure: true,
            lifetime_secs: 28_800,
        };
        let set = policy.open("v");
        assert_eq!(
            set.to_str().unwrap(),
            "tactician_session=v; Path=/ui; Max-Age=28800; HttpOnly; SameSite=Strict; Secure"
        );
        let plain = CookiePolicy {
            secure: false,
            ..policy
        };
        assert!(!plain.clear().to_str().unwrap().contains("Secure"));
        assert!(plain.clear().to_str().unwrap().contains("Max-Age=0"));
    }
}

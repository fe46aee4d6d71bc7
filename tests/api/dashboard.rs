//! The dashboard (`/ui`) on a real server: sessions and their cookie (`access`), each page's
//! figures against the JSON API's for the same users (`pages`), and the pages in a real
//! Chromium (`browser`).

mod access;
mod browser;
mod pages;

use reqwest::StatusCode;
use reqwest::header::{HeaderMap, LOCATION, SET_COOKIE};
use serde_json::json;
use tactician::sim::subjects::PANEL;

use std::time::Duration;

use crate::helpers::{TestApp, eventually, session};

/// A client that does not follow redirects, so that `303`s can be seen, with the session
/// cookie it was given, if any.
pub struct Browser {
    client: reqwest::Client,
    cookie: Option<String>,
}

/// A page as answered.
pub struct Page {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub body: String,
}

impl Page {
    /// Where a redirect points.
    pub fn location(&self) -> Option<&str> {
        self.headers.get(LOCATION).and_then(|v| v.to_str().ok())
    }

    /// The `Set-Cookie` header.
    pub fn set_cookie(&self) -> Option<&str> {
        self.headers.get(SET_COOKIE).and_then(|v| v.to_str().ok())
    }

    /// The text of the element labelled `data-figure="key"`.
    pub fn figure(&self, key: &str) -> String {
        figure(&self.body, key).unwrap_or_else(|| panic!("no figure {key} in {}", self.body))
    }

    /// The marks of the chart `id`.
    pub fn marks(&self, id: &str) -> usize {
        marks(&self.body, id).unwrap_or_else(|| panic!("no chart {id}"))
    }
}

/// The text of the element labelled `data-figure="key"` in `html`.
pub fn figure(html: &str, key: &str) -> Option<String> {
    let at = html.find(&format!("data-figure=\"{key}\""))?;
    let start = at + html[at..].find('>')? + 1;
    let end = start + html[start..].find('<')?;
    Some(html[start..end].to_string())
}

/// The marks of the chart `id` in `html`.
pub fn marks(html: &str, id: &str) -> Option<usize> {
    let start = html.find(&format!("<svg id=\"{id}\""))?;
    let end = start + html[start..].find("</svg>")?;
    Some(html[start..end].matches("class=\"mark\"").count())
}

/// The text of each cell in the body of the table `id`, row by row.
pub fn cells(html: &str, id: &str) -> Vec<Vec<String>> {
    let start = html
        .find(&format!("<table id=\"{id}\""))
        .unwrap_or_else(|| panic!("no table {id}"));
    let body = start + html[start..].find("<tbody>").unwrap();
    let end = body + html[body..].find("</tbody>").unwrap();
    html[body..end]
        .split("<tr>")
        .skip(1)
        .map(|row| {
            row.split("<td")
                .skip(1)
                .map(|cell| {
                    let text = &cell[cell.find('>').unwrap() + 1..];
                    let mut plain = String::new();
                    let mut in_tag = false;
                    for c in text.chars() {
                        match c {
                            '<' => in_tag = true,
                            '>' => in_tag = false,
                            _ if !in_tag => plain.push(c),
                            _ => {}
                        }
                    }
                    plain
                })
                .collect()
        })
        .collect()
}

/// The number of rows in the body of the table `id`.
pub fn rows(html: &str, id: &str) -> usize {
    cells(html, id).len()
}

impl Browser {
    pub fn new() -> Self {
        Self {
            client: reqwest::Client::builder()
                .redirect(reqwest::redirect::Policy::none())
                .build()
                .unwrap(),
            cookie: None,
        }
    }

    /// `GET path`, with the session cookie if there is one.
    pub async fn get(&self, app: &TestApp, path: &str) -> Page {
        let mut request = self.client.get(app.url(path));
        if let Some(c) = &self.cookie {
            request = request.header("cookie", c);
        }
        page(request.send().await.unwrap()).await
    }

    /// Posts the login form with `token`; keeps the cookie it sets.
    pub async fn login(&mut self, app: &TestApp, token: &str) -> Page {
        let answer = self
            .client
            .post(app.url("/ui/login"))
            .form(&[("token", token)])
            .send()
            .await
            .unwrap();
        let page = page(answer).await;
        if let Some(set) = page.set_cookie() {
            self.cookie = set.split(';').next().map(str::to_string);
        }
        page
    }

    /// Posts the sign-out form.
    pub async fn logout(&self, app: &TestApp) -> Page {
        let mut request = self.client.post(app.url("/ui/logout"));
        if let Some(c) = &self.cookie {
            request = request.header("cookie", c);
        }
        page(request.send().await.unwrap()).await
    }
}

async fn page(answer: reqwest::Response) -> Page {
    Page {
        status: answer.status(),
        headers: answer.headers().clone(),
        body: answer.text().await.unwrap(),
    }
}

/// The seeded fleet's users: three panel subjects who pass the gate, one who answers "yes"
/// to anything (gated), and one with too few events (collecting).
pub const FLEET: [&str; 5] = ["s1", "s2", "s3", "s4", "newcomer"];

/// Settings for a seeded fleet: each user retrained once, after all its events are in,
/// rather than every half second while they arrive (five folds and eight members a time).
pub fn fleet_settings(args: &mut tactician::config::ServeArgs) {
    args.retrain_debounce_ms = 1_500;
    args.retrain_max_delay_ms = 10_000;
}

/// Posts the seeded fleet and waits until every user has been through the gate.
pub async fn seed_fleet(app: &TestApp) {
    for (i, name) in FLEET[..4].iter().enumerate() {
        app.post_session(name, &session(&PANEL[i], 300 + i as u64))
            .await;
    }
    for i in 0..5 {
        let (status, _) = app
            .feedback(
                "newcomer",
                json!({"event_id": format!("n{i}"), "reward": 1, "action": "lane_keep",
                       "context": {"front_gap_m": 30 + i, "rear_gap_m": 20, "rear_speed_kph": 80}}),
            )
            .await;
        assert_eq!(status, StatusCode::CREATED);
    }
    for name in FLEET {
        app.settled_model(name).await;
    }
    eventually(Duration::from_secs(60), "the population model", || async {
        let (_, p) = app.get("/v1/population/model").await;
        (p["status"] == "active").then_some(())
    })
    .await;
}

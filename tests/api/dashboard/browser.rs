//! The pages in a real Chromium, driven through WebDriver: sign in, open each page for a
//! seeded fleet, check that each chart rendered with its marks, and take screenshots.
//! Skipped, saying so, where `chromedriver` is not installed (`.ci/run` installs it, and
//! sets `TACTICIAN_REQUIRE_BROWSER` so that the test fails instead);
//! `UPDATE_SCREENSHOTS=1` writes the screenshots to `docs/screenshots/`.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::json;

use super::{fleet_settings, seed_fleet};
use crate::helpers::{create_token, eventually, spawn_app_with};

/// The pages, the charts each must draw (any other chart on the page is checked too), and
/// the screenshot's name.
const PAGES: [(&str, &[&str], &str); 4] = [
    (
        "/ui/",
        &[
            "chart-status",
            "chart-steps",
            "chart-consistency",
            "chart-accuracy",
            "chart-decisions",
            "chart-feedback",
        ],
        "fleet",
    ),
    ("/ui/evaluation", &["chart-matrix"], "evaluation"),
    ("/ui/users", &[], "users"),
    ("/ui/users/s1", &["chart-history"], "user"),
];

/// The first of `candidates` that exists: a variable's path, then the usual places.
fn find(variable: &str, candidates: &[&str]) -> Option<PathBuf> {
    std::env::var_os(variable)
        .map(PathBuf::from)
        .into_iter()
        .chain(candidates.iter().map(PathBuf::from))
        .find(|p| p.is_file())
}

/// `chromedriver`, running on a port of its own until dropped.
struct Driver {
    child: Child,
    port: u16,
}

impl Driver {
    fn start(program: &Path) -> Self {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .unwrap();
        let child = Command::new(program)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        Self { child, port }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn connect(driver: &Driver, chromium: &Path) -> Client {
    let capabilities = json!({
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                     "--disable-dev-shm-usage", "--window-size=1280,1600"],
        },
    });
    let serde_json::Value::Object(capabilities) = capabilities else {
        unreachable!()
    };
    let url = format!("http://127.0.0.1:{}", driver.port);
    eventually(Duration::from_secs(20), "chromedriver", || {
        let (url, capabilities) = (url.clone(), capabilities.clone());
        async move {
            ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
                .capabilities(capabilities)
                .connect(&url)
                .await
                .ok()
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chromium_signs_in_and_draws_every_chart_with_its_marks() {
    let driver = find("TACTICIAN_CHROMEDRIVER", &["/usr/bin/chromedriver"]);
    let chromium = find("TACTICIAN_CHROMIUM", &["/usr/bin/chromium"]);
    let (Some(driver), Some(chromium)) = (driver, chromium) else {
        // CI installs them and sets this, so that a failed install fails the run.
        assert!(
            std::env::var_os("TACTICIAN_REQUIRE_BROWSER").is_none(),
            "TACTICIAN_REQUIRE_BROWSER is set but chromium or chromedriver is missing"
        );
        eprintln!(
            "chromium_signs_in_and_draws_every_chart_with_its_marks: skipped (no chromium and \
             chromedriver: install Debian's chromium and chromium-driver, as .ci/run does)"
        );
        return;
    };
    // Plain HTTP on loopback: the cookie without Secure.
    let app = spawn_app_with(|args| {
        fleet_settings(args);
        args.dashboard.ui_insecure_cookie = true;
    })
    .await;
    seed_fleet(&app).await;
    let (_, admin) = create_token(&app, None, json!({"role": "admin", "name": "browser"})).await;

    let driver = Driver::start(&driver);
    let browser = connect(&driver, &chromium).await;
    browser.goto(&app.url("/ui/")).await.unwrap();
    assert_eq!(
        browser.current_url().await.unwrap().path(),
        "/ui/login",
        "the pages ask for a session"
    );
    browser
        .find(Locator::Css("#token"))
        .await
        .unwrap()
        .send_keys(&admin)
        .await
        .unwrap();
    browser
        .find(Locator::Css("main button[type=submit]"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    eventually(Duration::from_secs(5), "the sign-in's redirect", || async {
        (browser.current_url().await.ok()?.path() == "/ui/").then_some(())
    })
    .await;

    let shots = match std::env::var_os("UPDATE_SCREENSHOTS") {
        Some(_) => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/screenshots"),
        None => std::env::temp_dir().join(format!("tactician-screens-{}", std::process::id())),
    };
    std::fs::create_dir_all(&shots).unwrap();
    for (path, charts, name) in PAGES {
        browser.goto(&app.url(path)).await.unwrap();
        assert_eq!(browser.current_url().await.unwrap().path(), path);
        let source = browser.source().await.unwrap();
        assert!(!source.contains(&admin), "{path} shows the token");
        let drawn: Vec<&str> = source
            .split("<svg id=\"")
            .skip(1)
            .filter_map(|rest| rest.split('"').next())
            .collect();
        for chart in charts {
            assert!(drawn.contains(chart), "{path}: no chart {chart}");
        }
        for chart in drawn {
            let svg = browser
                .find(Locator::Css(&format!("svg#{chart}")))
                .await
                .unwrap_or_else(|e| panic!("{path}: no chart {chart}: {e}"));
            let (_, _, width, height) = svg.rectangle().await.unwrap();
            assert!(
                width > 100.0 && height > 50.0,
                "{path}: {chart} is {width}×{height}"
            );
            let marks = browser
                .find_all(Locator::Css(&format!("svg#{chart} .mark")))
                .await
                .unwrap();
            assert!(!marks.is_empty(), "{path}: {chart} has no marks");
            let expected = super::marks(&source, chart).unwrap();
            assert_eq!(marks.len(), expected, "{path}: {chart}");
        }
        let png = browser.screenshot().await.unwrap();
        assert!(png.starts_with(b"\x89PNG"), "{path}: not a PNG");
        std::fs::write(shots.join(format!("{name}.png")), png).unwrap();
    }
    browser
        .find(Locator::Css("form.session button"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    eventually(
        Duration::from_secs(5),
        "the sign-out's redirect",
        || async { (browser.current_url().await.ok()?.path() == "/ui/login").then_some(()) },
    )
    .await;
    browser.goto(&app.url("/ui/")).await.unwrap();
    assert_eq!(
        browser.current_url().await.unwrap().path(),
        "/ui/login",
        "signed out"
    );
    browser.close().await.unwrap();
}

//! The pages in a real Chromium, driven through WebDriver: sign in, open each page for a
//! seeded fleet, check that each chart rendered with its marks, and take screenshots.
//! Skipped, saying so, where `chromedriver` is not installed (`.ci/run` installs it);
//! `UPDATE_SCREENSHOTS=1` writes the screenshots to `docs/screenshots/`.

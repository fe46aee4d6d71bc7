//! The dashboard's pages, one module each, and the small formatting they share.

pub mod evaluation;
pub mod fleet;
pub mod login;
pub mod user;
pub mod users;

use std::collections::HashMap;

use maud::{Markup, html};

use crate::domain::timestamp::Timestamp;

/// A labelled figure: `data-figure` names it for tests and scrapers.
pub fn figure(key: &str, label: &str, value: &str) -> Markup {
    html! {
        dt { (label) }
        dd data-figure=(key) { (value) }
    }
}

/// A fraction to three decimals, as the API's numbers read; a dash when there is none.
pub fn ratio(value: Option<f64>) -> String {
    value.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"))
}

/// The [`ratio`] of every value of a matrix, each distinct value formatted once: a matrix of
/// 200 users holds 40 000 accuracies but few distinct ones (fractions of a test set).
pub struct RatioTexts(HashMap<u64, String>);

impl RatioTexts {
    /// The texts of `cells`' values.
    pub fn of(cells: &[Vec<Option<f64>>]) -> Self {
        let mut texts = HashMap::new();
        for v in cells.iter().flatten().flatten() {
            texts.entry(v.to_bits()).or_insert_with(|| ratio(Some(*v)));
        }
        Self(texts)
    }

    /// The text of `value`.
    pub fn get(&self, value: Option<f64>) -> &str {
        value
            .and_then(|v| self.0.get(&v.to_bits()))
            .map_or("–", String::as_str)
    }
}

/// A fraction as a percentage.
pub fn percent(value: f64) -> String {
    format!("{:.0} %", value * 100.0)
}

/// The UTC time of day of `ms`, `HH:MM:SS`.
pub fn time_of_day(ms: i64) -> String {
    let text = Timestamp::from_unix_ms(ms).to_rfc3339();
    text.get(11..19).unwrap_or(&text).to_string()
}

//! Charts as inline SVG, drawn on the server: bars (counts, histograms, activity), a heat
//! map, and lines over a shared x axis. Every mark is an element of class `mark` with its
//! own `<title>`, which a browser shows on hover; each page puts a table of the same values
//! beside the chart. Written here, on the page's own HTML writer, rather than with a plotting
//! crate: the charts are rectangles, circles and polylines, while `plotters`' SVG backend
//! needs font files to lay out its text and gives no mark a `<title>` of its own.

use std::collections::HashMap;
use std::fmt::Write;

use maud::{Markup, Render, html};

/// Outer size of a chart, in SVG units (scaled down to the page's width).
const WIDTH: f64 = 640.0;
const HEIGHT: f64 = 240.0;
/// Room for the axes' labels.
const LEFT: f64 = 48.0;
const RIGHT: f64 = 12.0;
const TOP: f64 = 12.0;
const BOTTOM: f64 = 40.0;

/// A number for an SVG attribute, to a tenth, written straight into the page: a heat map
/// of 200 users writes 160 000 of them.
#[derive(Debug, Clone, Copy)]
struct N(f64);

impl Render for N {
    fn render_to(&self, buffer: &mut String) {
        let _ = write!(buffer, "{:.1}", self.0);
    }
}

/// A colour of [`rgb`], grey for no value, written straight into the page.
#[derive(Debug, Clone, Copy)]
struct Shade(Option<f64>);

impl Render for Shade {
    fn render_to(&self, buffer: &mut String) {
        match self.0 {
            Some(value) => {
                let [r, g, b] = rgb(value);
                let _ = write!(buffer, "#{r:02x}{g:02x}{b:02x}");
            }
            None => buffer.push_str("#d5dbe1"),
        }
    }
}

/// The root of a chart: its id, its accessible name, and its contents.
fn frame(id: &str, caption: &str, width: f64, height: f64, body: Markup) -> Markup {
    html! {
        svg id=(id) class="chart" role="img" aria-label=(caption)
            viewBox={ "0 0 " (N(width)) " " (N(height)) } width=(N(width)) height=(N(height))
            xmlns="http://www.w3.org/2000/svg" {
            title { (caption) }
            (body)
        }
    }
}

/// One bar: its label on the x axis (or empty), its height, and what hovering it says.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    /// Shown under the bar; long runs of bars label only some.
    pub label: String,
    /// Its height.
    pub value: f64,
    /// The hover text.
    pub title: String,
}

/// A vertical line across the plot at a position of the x axis, with its label.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Where, as a fraction of the x axis.
    pub at: f64,
    /// What it marks.
    pub label: String,
}

/// What the x axis of a bar chart is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Each bar is a category, labelled under its middle.
    Categories,
    /// The bars are equal bins over [0, 1], the axis ticked every 0.1.
    Unit,
}

/// A bar chart of `bars` in order, on a y axis from 0 to the largest value, with an optional
/// marker (a threshold on a histogram's axis).
pub fn bars(id: &str, caption: &str, bars: &[Bar], axis: Axis, marker: Option<&Marker>) -> Markup {
    let (plot_w, plot_h) = (WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM);
    let top = bars.iter().map(|b| b.value).fold(0.0, f64::max).max(1.0);
    let slot = plot_w / bars.len().max(1) as f64;
    let gap = (slot * 0.15).min(6.0);
    // Label at most about 12 bars, evenly.
    let every = bars.len().div_ceil(12).max(1);
    html! {
        (frame(id, caption, WIDTH, HEIGHT, html! {
            line x1=(N(LEFT)) y1=(N(TOP + plot_h)) x2=(N(LEFT + plot_w)) y2=(N(TOP + plot_h)) stroke="#8a96a3" {}
            text x=(N(LEFT - 6.0)) y=(N(TOP + 4.0)) text-anchor="end" { (fmt_count(top)) }
            text x=(N(LEFT - 6.0)) y=(N(TOP + plot_h)) text-anchor="end" { "0" }
            @for (i, bar) in bars.iter().enumerate() {
                @let h = plot_h * (bar.value.max(0.0) / top);
                @let x = LEFT + slot * i as f64 + gap / 2.0;
                rect class="mark" x=(N(x)) y=(N(TOP + plot_h - h)) width=(N(slot - gap)) height=(N(h))
                    fill="#3d7fc4" data-value=(bar.value) {
                    title { (bar.title) }
                }
                @if axis == Axis::Categories && i % every == 0 && !bar.label.is_empty() {
                    text x=(N(x + (slot - gap) / 2.0)) y=(N(TOP + plot_h + 14.0)) text-anchor="middle" { (bar.label) }
                }
            }
            @if axis == Axis::Unit {
                @for k in 0..=10 {
                    @let x = LEFT + plot_w * f64::from(k) / 10.0;
                    line x1=(N(x)) y1=(N(TOP + plot_h)) x2=(N(x)) y2=(N(TOP + plot_h + 4.0)) stroke="#8a96a3" {}
                    text x=(N(x)) y=(N(TOP + plot_h + 16.0)) text-anchor="middle" { (format!("{:.1}", f64::from(k) / 10.0)) }
                }
            }
            @if let Some(m) = marker {
                @let x = LEFT + plot_w * m.at.clamp(0.0, 1.0);
                line x1=(N(x)) y1=(N(TOP)) x2=(N(x)) y2=(N(TOP + plot_h)) stroke="#c0392b" stroke-width="2" stroke-dasharray="5 3" {
                    title { (m.label) }
                }
                text x=(N(x + 4.0)) y=(N(TOP + 10.0)) fill="#c0392b" { (m.label) }
            }
        }))
    }
}

/// A count for an axis: an integer when it is one.
fn fmt_count(x: f64) -> String {
    if x.fract() == 0.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.2}")
    }
}

/// The lowest value the heat map's scale tells apart: a two-armed choice at random is right
/// half the time, so accuracies below it all get the palest colour.
pub const SCALE_FLOOR: f64 = 0.5;

/// The colour of an accuracy: from pale yellow ([`SCALE_FLOOR`] and below) to dark blue (1).
fn rgb(value: f64) -> [u8; 3] {
    // Three stops, so that the middle of the scale is a colour rather than a grey.
    const STOPS: [[f64; 3]; 3] = [
        [255.0, 247.0, 188.0],
        [65.0, 182.0, 196.0],
        [8.0, 48.0, 107.0],
    ];
    let t = 2.0 * ((value - SCALE_FLOOR) / (1.0 - SCALE_FLOOR)).clamp(0.0, 1.0);
    let (from, to, t) = if t <= 1.0 {
        (STOPS[0], STOPS[1], t)
    } else {
        (STOPS[1], STOPS[2], t - 1.0)
    };
    let mix = |k: usize| (from[k] + (to[k] - from[k]) * t).round() as u8;
    [mix(0), mix(1), mix(2)]
}

/// Whether text on [`rgb`]'s colour of `value` reads better white.
fn dark(value: f64) -> bool {
    value > SCALE_FLOOR + 0.6 * (1.0 - SCALE_FLOOR)
}

/// A heat map of `cells[i][j]` (accuracies; `None` is drawn grey), with `rows` down the
/// side and `columns` along the top; each cell's hover text is `describe(i, j)`, a colon and
/// its value to three decimals. Names are written beside the cells while there are few enough
/// to read, values inside them while they fit.
///
/// A matrix of 200 users is 40 000 cells, so what repeats is formatted once: the cells'
/// positions per row and column, and each distinct value's colour and text (accuracies are
/// fractions of a test set, so there are few).
pub fn heat_map(
    id: &str,
    caption: &str,
    rows: &[String],
    columns: &[String],
    cells: &[Vec<Option<f64>>],
    describe: impl Fn(usize, usize) -> String,
) -> Markup {
    let cell = (480.0 / columns.len().max(rows.len()).max(1) as f64).clamp(2.0, 44.0);
    let labelled = cell >= 10.0;
    let written = cell >= 36.0;
    let margin = if labelled { 90.0 } else { 8.0 };
    let (width, height) = (
        margin + cell * columns.len() as f64 + 70.0,
        margin + cell * rows.len() as f64 + 8.0,
    );
    let at = |k: usize| N(margin + cell * k as f64).render();
    let xs: Vec<Markup> = (0..columns.len()).map(at).collect();
    let ys: Vec<Markup> = (0..rows.len()).map(at).collect();
    let size = N(cell).render();
    let mut looks: HashMap<u64, (Markup, String)> = HashMap::new();
    for value in cells.iter().flatten().flatten() {
        looks
            .entry(value.to_bits())
            .or_insert_with(|| (Shade(Some(*value)).render(), format!("{value:.3}")));
    }
    let grey = Shade(None).render();
    let look = |value: &Option<f64>| match value {
        Some(v) => looks
            .get(&v.to_bits())
            .map_or((&grey, "–"), |(fill, text)| (fill, text.as_str())),
        None => (&grey, "–"),
    };
    html! {
        (frame(id, caption, width, height, html! {
            @if labelled {
                @for (j, c) in columns.iter().enumerate() {
                    text x=(N(margin + cell * j as f64 + cell / 2.0)) y=(N(margin - 6.0))
                        transform={ "rotate(-45 " (N(margin + cell * j as f64 + cell / 2.0)) " " (N(margin - 6.0)) ")" } { (c) }
                }
                @for (i, r) in rows.iter().enumerate() {
                    text x=(N(margin - 6.0)) y=(N(margin + cell * i as f64 + cell * 0.7)) text-anchor="end" { (r) }
                }
            }
            @for (i, row) in cells.iter().enumerate() {
                @for (j, value) in row.iter().enumerate() {
                    @let (fill, text) = look(value);
                    rect class="mark" x=(xs[j]) y=(ys[i]) width=(size) height=(size) fill=(fill) {
                        title { (describe(i, j)) ": " (text) }
                    }
                    @if let (true, Some(v)) = (written, value) {
                        text x=(N(margin + cell * (j as f64 + 0.5))) y=(N(margin + cell * (i as f64 + 0.6)))
                            text-anchor="middle" fill=(if dark(*v) { "#fff" } else { "#1d2733" }) { (format_args!("{v:.2}")) }
                    }
                }
            }
            // The legend: the scale from chance to 1.
            @let x = margin + cell * columns.len() as f64 + 16.0;
            @for k in 0..10 {
                rect x=(N(x)) y=(N(margin + 12.0 * (9 - k) as f64)) width="14" height="12"
                    fill=(Shade(Some(SCALE_FLOOR + (1.0 - SCALE_FLOOR) * f64::from(k) / 9.0))) {}
            }
            text x=(N(x + 18.0)) y=(N(margin + 10.0)) { "1" }
            text x=(N(x + 18.0)) y=(N(margin + 118.0)) { "≤ " (SCALE_FLOOR) }
        }))
    }
}

/// One point of a line, with what hovering it says.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Its position on the x axis.
    pub x: f64,
    /// Its value, in [0, 1].
    pub y: f64,
    /// The hover text.
    pub title: String,
}

/// A named line of points, in x order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Its name, in the legend.
    pub name: String,
    /// Its colour.
    pub colour: &'static str,
    /// Its points.
    pub points: Vec<Point>,
}

/// Lines of values in [0, 1] over a shared x axis from `x_range.0` to `x_range.1`, each point
/// a mark, with `x_ticks` labelled under the axis and an optional horizontal marker (a
/// threshold, at its value).
pub fn lines(
    id: &str,
    caption: &str,
    series: &[Series],
    x_range: (f64, f64),
    x_ticks: &[(f64, String)],
    marker: Option<&Marker>,
) -> Markup {
    let (plot_w, plot_h) = (WIDTH - LEFT - RIGHT - 110.0, HEIGHT - TOP - BOTTOM);
    let span = (x_range.1 - x_range.0).max(f64::EPSILON);
    let x_of = |x: f64| LEFT + plot_w * ((x - x_range.0) / span).clamp(0.0, 1.0);
    let y_of = |y: f64| TOP + plot_h * (1.0 - y.clamp(0.0, 1.0));
    html! {
        (frame(id, caption, WIDTH, HEIGHT, html! {
            line x1=(N(LEFT)) y1=(N(TOP + plot_h)) x2=(N(LEFT + plot_w)) y2=(N(TOP + plot_h)) stroke="#8a96a3" {}
            @for tick in [0.0, 0.5, 1.0] {
                line x1=(N(LEFT)) y1=(N(y_of(tick))) x2=(N(LEFT + plot_w)) y2=(N(y_of(tick))) stroke="#e3e8ee" {}
                text x=(N(LEFT - 6.0)) y=(N(y_of(tick) + 4.0)) text-anchor="end" { (format!("{tick:.1}")) }
            }
            @for (x, label) in x_ticks {
                text x=(N(x_of(*x))) y=(N(TOP + plot_h + 14.0)) text-anchor="middle" { (label) }
            }
            @if let Some(m) = marker {
                line x1=(N(LEFT)) y1=(N(y_of(m.at))) x2=(N(LEFT + plot_w)) y2=(N(y_of(m.at)))
                    stroke="#c0392b" stroke-dasharray="5 3" {
                    title { (m.label) }
                }
            }
            @for (k, s) in series.iter().enumerate() {
                @let path: Vec<String> = s.points.iter().map(|p| format!("{:.1},{:.1}", x_of(p.x), y_of(p.y))).collect();
                polyline points=(path.join(" ")) fill="none" stroke=(s.colour) stroke-width="1.5" {}
                @for p in &s.points {
                    circle class="mark" cx=(N(x_of(p.x))) cy=(N(y_of(p.y))) r="3.5" fill=(s.colour) {
                        title { (p.title) }
                    }
                }
                @let ly = TOP + 14.0 + 18.0 * k as f64;
                rect x=(N(LEFT + plot_w + 16.0)) y=(N(ly - 9.0)) width="12" height="12" fill=(s.colour) {}
                text x=(N(LEFT + plot_w + 32.0)) y=(N(ly + 1.0)) { (s.name) }
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn marks(svg: &str) -> usize {
        svg.matches("class=\"mark\"").count()
    }

    #[test]
    fn every_bar_is_a_mark_with_its_title_even_at_zero() {
        let data: Vec<Bar> = (0..20)
            .map(|i| Bar {
                label: format!("{i}"),
                value: f64::from(i % 3),
                title: format!("bin {i}: {}", i % 3),
            })
            .collect();
        let marker = Marker {
            at: 0.6,
            label: "threshold 0.6".into(),
        };
        let svg = bars("h", "A histogram", &data, Axis::Unit, Some(&marker)).into_string();
        assert_eq!(marks(&svg), 20);
        assert!(svg.contains("<title>bin 7: 1</title>"));
        assert!(svg.contains("threshold 0.6"));
        assert!(svg.starts_with("<svg id=\"h\""));
    }

    #[test]
    fn a_heat_map_has_a_mark_per_cell_and_escapes_names() {
        let names = vec!["a<b".to_string(), "c".to_string()];
        let cells = vec![vec![Some(0.9), None], vec![Some(0.1), Some(1.0)]];
        let svg = heat_map("m", "Matrix", &names, &names, &cells, |i, j| {
            format!("{} on {}", names[i], names[j])
        })
        .into_string();
        assert_eq!(marks(&svg), 4);
        assert!(svg.contains("<title>a&lt;b on c: –</title>") && !svg.contains("a<b"));
        assert!(svg.contains("<title>c on a&lt;b: 0.100</title>"));
        let shade = |v: f64| Shade(Some(v)).render().into_string();
        assert_eq!(shade(0.0), "#fff7bc");
        assert_eq!(shade(SCALE_FLOOR), "#fff7bc");
        assert_eq!(shade(1.0), "#08306b");
        assert_eq!(Shade(None).render().into_string(), "#d5dbe1");
    }

    #[test]
    fn lines_mark_every_point() {
        let s = Series {
            name: "train".into(),
            colour: "#000",
            points: (0..5)
                .map(|i| Point {
                    x: f64::from(i),
                    y: 0.2 * f64::from(i),
                    title: format!("step {i}"),
                })
                .collect(),
        };
        let svg = lines("l", "Curve", &[s.clone(), s], (0.0, 4.0), &[], None).into_string();
        assert_eq!(marks(&svg), 10);
        assert_eq!(svg.matches("<polyline").count(), 2);
    }
}

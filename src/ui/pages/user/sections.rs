//! The user page's longer sections: how the shown model was trained, the versions, and the
//! recent feedback.

use maud::{Markup, html};

use super::{RECENT_FEEDBACK, exploration_share};
use crate::http::models::{UserModel, VersionView};
use crate::learn::off_policy::Estimate;
use crate::serving::decision_id::DecisionClaims;
use crate::store::feedback::StoredFeedback;
use crate::ui::charts::{Point, Series, lines};
use crate::ui::pages::{figure, ratio};

/// The learning curve, the candidates selection scored, the prior and the off-policy
/// estimates of the model the user's page shows.
pub fn training(m: &UserModel) -> Markup {
    let Some(t) = &m.training else {
        return html! { h2 { "Training" } p { "No model has been trained for this user yet." } };
    };
    let estimate_row = |name: &str, e: &Option<Estimate>| {
        html! {
            tr {
                td { (name) }
                @match e {
                    Some(e) => {
                        td.n { (e.events) } td.n { (format!("{:.3}", e.ips)) } td.n { (format!("{:.3}", e.snips)) }
                        td.n { (format!("[{:.3}, {:.3}]", e.snips_low, e.snips_high)) }
                    }
                    None => { td.n colspan="4" { "no logged decisions with known propensities" } }
                }
            }
        }
    };
    html! {
        h2 { "Learning curve of the latest training" }
        @match &t.curve {
            Some(curve) if !curve.is_empty() => {
                @let last = curve.last().map_or(1.0, |p| f64::from(p.step));
                @let series = [
                    ("train", "#3d7fc4", curve.iter().map(|p| (p.step, p.train_accuracy)).collect::<Vec<_>>()),
                    ("validation", "#e08a1e", curve.iter().map(|p| (p.step, p.validation_accuracy)).collect()),
                ].map(|(name, colour, points)| Series {
                    name: name.to_string(),
                    colour,
                    points: points.into_iter().map(|(step, y)| Point {
                        x: f64::from(step), y, title: format!("step {step}: {name} accuracy {y:.3}"),
                    }).collect(),
                });
                section.chart {
                    (lines("chart-curve", "Training and validation accuracy by gradient step", &series,
                        (0.0, last.max(1.0)), &[(0.0, "0".into()), (last, format!("step {last}"))], None))
                    div.scroll {
                        table #curve {
                            thead { tr { th.n { "step" } th.n { "train" } th.n { "validation" } } }
                            tbody {
                                @for p in curve {
                                    tr { td.n { (p.step) } td.n { (format!("{:.3}", p.train_accuracy)) } td.n { (format!("{:.3}", p.validation_accuracy)) } }
                                }
                            }
                        }
                    }
                }
            }
            _ => {
                p { "The " (t.learner.to_string()) " learner has no learning curve: it converges in "
                    (t.steps) " Newton steps. Its candidates below were scored on held-out answers." }
            }
        }
        h2 { "Model selection" }
        dl.figures {
            (figure("selection", "Selection", &format!("{:?}", t.selection).to_lowercase()))
            (figure("chosen-learner", "Chosen learner", &t.learner.to_string()))
            (figure("ensemble-members", "Ensemble members", &t.ensemble_members.to_string()))
            @if let Some(p) = &t.prior {
                (figure("prior-version", "Population prior", &format!("version {}", p.population_version)))
                (figure("prior-weight", "Personal share", &format!("{:.3}", p.weight)))
            }
        }
        @if !t.candidates.is_empty() {
            table #candidates {
                thead { tr { th { "learner" } th.n { "strength" } th.n { "held-out accuracy" } th.n { "standard error" } th.n { "folds" } th.n { "SNIPS" } } }
                tbody {
                    @for c in &t.candidates {
                        tr {
                            td { (c.learner.to_string()) }
                            td.n { (c.strength.map_or("–".into(), |s| format!("{s}"))) }
                            td.n { (ratio(c.cv_accuracy)) }
                            td.n { (ratio(c.standard_error)) }
                            td.n { (c.folds) }
                            td.n { (ratio(c.off_policy.map(|e| e.snips))) }
                        }
                    }
                }
            }
        }
        h2 { "Off-policy estimates" }
        @match &t.off_policy {
            Some(o) => {
                table #off-policy {
                    thead { tr { th { "policy" } th.n { "decisions" } th.n { "IPS" } th.n { "SNIPS" } th.n { "95 % interval" } } }
                    tbody {
                        (estimate_row("chosen candidate (cross-fitted)", &o.chosen))
                        (estimate_row("uniform coin", &o.uniform))
                        (estimate_row("model published before", &o.active))
                    }
                }
            }
            None => { p { "This model was trained before off-policy estimates were kept." } }
        }
    }
}

/// The trained versions, newest first.
pub fn versions(versions: &[VersionView]) -> Markup {
    html! {
        h2 { "Versions" }
        @if versions.is_empty() {
            p { "No candidate has been trained." }
        } @else {
            div.scroll {
                table #versions {
                    thead {
                        tr {
                            th.n { "version" } th { "trained" } th { "published" } th { "learner" } th.n { "events" }
                            th.n { "train" } th.n { "validation" } th.n { "test" } th { "why" }
                        }
                    }
                    tbody {
                        @for v in versions {
                            tr {
                                td.n { (v.version) }
                                td { (v.trained_at.to_rfc3339()) }
                                td { @if v.published { "yes" } @else { "no" } }
                                td { (v.training.learner.to_string()) }
                                td.n { (v.feedback_events) }
                                td.n { (ratio(v.accuracy.train)) }
                                td.n { (ratio(v.accuracy.validation)) }
                                td.n { (ratio(v.accuracy.test)) }
                                td { (v.reasons.last().map_or("", String::as_str)) }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The latest feedback, with its decision's strategy and propensity where the event redeemed
/// one.
pub fn feedback(events: &[StoredFeedback], decisions: &[Option<DecisionClaims>]) -> Markup {
    html! {
        h2 { "Recent feedback" }
        @if events.is_empty() {
            p { "No feedback is stored." }
        } @else {
            dl.figures {
                (figure("exploration-share", "Explored decisions among the recent feedback's",
                    &ratio(exploration_share(decisions))))
            }
            p.note { "The latest " (events.len()) " of at most " (RECENT_FEEDBACK) " events, newest first." }
            div.scroll {
                table #feedback {
                    thead {
                        tr {
                            th { "occurred" } th.n { "front gap m" } th.n { "rear gap m" } th.n { "rear km/h" }
                            th { "action" } th { "answer" } th { "policy" } th { "strategy" } th { "explored" } th.n { "propensity" }
                        }
                    }
                    tbody {
                        @for (f, d) in events.iter().zip(decisions) {
                            @let [front, rear, speed] = f.context.values();
                            tr {
                                td { (f.occurred_at.to_rfc3339()) }
                                td.n { (format!("{front:.1}")) } td.n { (format!("{rear:.1}")) } td.n { (format!("{speed:.1}")) }
                                td { (f.action.as_str()) }
                                td { @if f.reward.as_i64() > 0 { "yes" } @else { "no" } }
                                td { (f.policy_source.map_or("–", |s| s.as_str()))
                                    @if let Some(v) = f.model_version { " v" (v) } }
                                td { (d.map_or("–", |c| c.strategy.as_str())) }
                                td { (d.map_or("–", |c| if c.explored { "yes" } else { "no" })) }
                                td.n { (format!("{:.3}", d.map_or(f.propensity, |c| c.propensity))) }
                            }
                        }
                    }
                }
            }
        }
    }
}

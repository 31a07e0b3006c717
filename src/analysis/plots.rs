//! Pictures for people: a fit's measured and fitted waveforms with its indices, its
//! profile likelihoods, and a participant's parameters over the visits with their 95 %
//! intervals and bound hits. SVG, drawn with
//! `plotters` (its SVG backend writes text as SVG text, so no fonts are needed).

use super::report::FitReport;
use super::tracking::Series;
use crate::fit::determination::Determination;
use crate::fit::profile::Profiles;
use crate::model::ParamName;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// A chart with linear axes of f64 on either side.
type LinearChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Why a picture could not be drawn.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("cannot draw: {0}")]
pub struct PlotError(String);

/// A drawing failure as a [`PlotError`], with the backend's message.
fn err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError(e.to_string())
}

/// The range of `values` padded by 8 % of its width (at least 1e-6) on each side: an
/// axis on which every value shows clear of the frame.
fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let pad = 0.08 * (hi - lo).max(1e-6);
    (lo - pad, hi + pad)
}

const MEASURED: RGBColor = RGBColor(40, 40, 40);
const FITTED: RGBColor = RGBColor(200, 40, 40);
const CONVENTIONAL: RGBColor = RGBColor(30, 90, 200);

/// Measured and fitted pressure (top) and flow (bottom) over the cycle, with the
/// clinical indices of the fit in the title and the parameters the data do not
/// determine named under it.
pub fn fit_plot(report: &FitReport) -> Result<String, PlotError> {
    let w = &report.waveforms;
    let ix = &report.indices;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 640)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let title = format!(
            "{} loop fit: P_sys {:.1} / P_dia {:.1} mmHg, SV {:.1} mL, MAP {:.1} mmHg, cost {:.3e}",
            report.model, ix.p_sys, ix.p_dia, ix.sv_volume, ix.map, report.cost
        );
        let root = root.titled(&title, ("sans-serif", 18)).map_err(err)?;
        let undetermined: Vec<&str> = report
            .uncertainty
            .parameters
            .iter()
            .filter(|p| p.determination == Determination::NotDetermined)
            .map(|p| p.name.as_str())
            .collect();
        let root = if undetermined.is_empty() {
            root
        } else {
            let note = format!(
                "not determined by the data (their values are assumptions): {}",
                undetermined.join(", ")
            );
            root.titled(&note, ("sans-serif", 14).into_font().color(&FITTED))
                .map_err(err)?
        };
        let panels = root.split_evenly((2, 1));
        let t_max = w.t.last().copied().unwrap_or(1.0) * (1.0 + 1.0 / w.t.len().max(1) as f64);
        for (panel, (label, measured, fitted)) in panels.iter().zip([
            ("pressure (mmHg)", &w.pressure_measured, &w.pressure_fitted),
            ("flow (mL/s)", &w.flow_measured, &w.flow_fitted),
        ]) {
            let (lo, hi) = bounds(measured.iter().chain(fitted.iter()).copied());
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(56)
                .build_cartesian_2d(0.0..t_max, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("time from the systolic upstroke (s)")
                .y_desc(label)
                .draw()
                .map_err(err)?;
            chart
                .draw_series(
                    w.t.iter()
                        .zip(measured.iter())
                        .map(|(t, v)| Circle::new((*t, *v), 2, MEASURED.filled())),
                )
                .map_err(err)?
                .label(format!("measured {label}"))
                .legend(|(x, y)| Circle::new((x + 9, y), 3, MEASURED.filled()));
            chart
                .draw_series(LineSeries::new(
                    w.t.iter().copied().zip(fitted.iter().copied()),
                    FITTED.stroke_width(2),
                ))
                .map_err(err)?
                .label(format!("fitted {label}"))
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], FITTED.stroke_width(2))
                });
            if let Some(wk) = report
                .windkessel
                .as_ref()
                .filter(|_| label.starts_with("pressure"))
            {
                chart
                    .draw_series(LineSeries::new(
                        w.t.iter()
                            .copied()
                            .zip(wk.fit.pressure_fitted.iter().copied()),
                        CONVENTIONAL.stroke_width(1),
                    ))
                    .map_err(err)?
                    .label(windkessel_label(wk))
                    .legend(|(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], CONVENTIONAL.stroke_width(1))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// The legend of the isolated Windkessel's pressure: its estimates, each marked where
/// the data do not determine it.
fn windkessel_label(wk: &super::report::WindkesselReport) -> String {
    let values: Vec<String> = wk
        .fit
        .uncertainty
        .parameters
        .iter()
        .map(|u| {
            let mark = if u.determination == Determination::NotDetermined {
                " (not determined)"
            } else {
                ""
            };
            format!("{} {:.3}{mark}", u.name, u.estimate)
        })
        .collect();
    format!("isolated Windkessel pressure: {}", values.join(", "))
}

const MODIFIED: RGBColor = RGBColor(30, 90, 200);

/// A what-if on a twin: pressure (top) and flow (bottom) of the fitted twin and of the
/// modified one over the cycle, the changes and the main indices in the title.
pub fn what_if_plot(w: &super::whatif::WhatIf) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 660)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let root = root
            .titled(&what_if_title(w), ("sans-serif", 17))
            .map_err(err)?;
        let root = match w.fit.as_ref().filter(|t| t.doubtful()) {
            Some(t) => root
                .titled(
                    &caution_note(t),
                    ("sans-serif", 14).into_font().color(&FITTED),
                )
                .map_err(err)?,
            None => root,
        };
        let panels = root.split_evenly((2, 1));
        let (a, b) = (&w.fitted.simulation, &w.modified.simulation);
        let period = a.t.last().copied().unwrap_or(1.0) * (1.0 + 1.0 / a.t.len().max(1) as f64);
        let t_max = period.max(b.t.last().copied().unwrap_or(0.0));
        for (panel, (label, fitted, modified)) in panels.iter().zip([
            ("aortic pressure (mmHg)", (&a.t, &a.p_ao), (&b.t, &b.p_ao)),
            ("aortic flow (mL/s)", (&a.t, &a.q_ao), (&b.t, &b.q_ao)),
        ]) {
            let (lo, hi) = bounds(fitted.1.iter().chain(modified.1.iter()).copied());
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(56)
                .build_cartesian_2d(0.0..t_max, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("time from the cycle start (s)")
                .y_desc(label)
                .draw()
                .map_err(err)?;
            for ((t, v), name, color) in
                [(fitted, "fitted", FITTED), (modified, "modified", MODIFIED)]
            {
                chart
                    .draw_series(LineSeries::new(
                        t.iter().copied().zip(v.iter().copied()),
                        color.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(format!("{name} twin"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// A what-if's title: the model, the changes made (absolute, or relative in %), and
/// P_sys, P_dia (mmHg) and SV (mL) of the fitted and the modified twin.
fn what_if_title(w: &super::whatif::WhatIf) -> String {
    let changes: Vec<String> = w
        .changes
        .iter()
        .map(|(name, change)| match change {
            super::whatif::ParamChange::Absolute(v) => format!("{name} = {v}"),
            super::whatif::ParamChange::Relative(f) => format!("{name} {:+.1} %", 100.0 * f),
        })
        .collect();
    let ix = |name: &str, label: &str, unit: &str| {
        let c = w.indices[name];
        format!("{label} {:.1} → {:.1} {unit}", c.fitted, c.modified)
    };
    format!(
        "{} loop twin, {}: {}, {}, {}",
        w.model,
        changes.join(", "),
        ix("p_sys", "P_sys", "mmHg"),
        ix("p_dia", "P_dia", "mmHg"),
        ix("sv", "SV", "mL")
    )
}

/// The caution under a what-if's title on a doubtful fit: whether it converged, and the
/// parameters the data do not determine or that sit at a bound.
fn caution_note(t: &super::whatif::TwinTrust) -> String {
    let mut doubts = Vec::new();
    if !t.converged {
        doubts.push("the fit did not converge".to_string());
    }
    let list = |v: &[ParamName]| v.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(", ");
    if !t.not_determined.is_empty() {
        doubts.push(format!(
            "not determined by the data (assumed): {}",
            list(&t.not_determined)
        ));
    }
    if !t.at_bound.is_empty() {
        doubts.push(format!("at a bound: {}", list(&t.at_bound)));
    }
    format!("caution — {}", doubts.join("; "))
}

/// A legend in its own strip beside a chart: a marker and a label per entry.
fn side_legend(
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    entries: &[(String, RGBColor, bool)],
) -> Result<(), PlotError> {
    for (k, (label, color, triangle)) in entries.iter().enumerate() {
        let y = 30 + 22 * k as i32;
        if *triangle {
            area.draw(&TriangleMarker::new((12, y), 5, color.filled()))
                .map_err(err)?;
        } else {
            area.draw(&Circle::new((12, y), 4, color.filled()))
                .map_err(err)?;
        }
        area.draw(&Text::new(label.clone(), (24, y - 7), ("sans-serif", 13)))
            .map_err(err)?;
    }
    Ok(())
}

/// Visit labels at most this many to a panel's axis: with more visits only every k-th
/// is written, so that dates do not print over each other.
pub const MAX_VISIT_LABELS: usize = 10;

/// Each estimated parameter of `series` over its visits, one panel each: the estimate
/// with its 95 % interval as a bar where the data determine it, a hollow circle without
/// a bar where they do not (the value is an assumption, and its interval — up to the
/// whole box — would only squash the axis), a cross for a fit that did not converge, and
/// the conventional estimate where there is one.
pub fn trend_plot(series: &Series) -> Result<String, PlotError> {
    let names: Vec<ParamName> = series
        .visits
        .first()
        .map(|v| v.fit.params.keys().copied().collect())
        .unwrap_or_default();
    if names.is_empty() {
        return Err(PlotError("the series has no fitted visit".into()));
    }
    let mut svg = String::new();
    {
        let height = 70 + 190 * names.len() as u32;
        let root = SVGBackend::with_string(&mut svg, (900, height)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let waveform = match &series.transfer {
            Some(transfer) => format!(
                "{} pressure made central ({transfer})",
                series.pressure_kind.as_str()
            ),
            None => format!("{} pressure", series.pressure_kind.as_str()),
        };
        let title = format!(
            "{} loop, {waveform}: {} visit(s) (bars: 95 % interval; hollow: not determined by the data, an assumption; x: not converged; ▲/▼: resolvable change from the visit before, P(increase) > 0.975 / < 0.025; blue: conventional)",
            series.model,
            series.visits.len()
        );
        let root = root.titled(&title, ("sans-serif", 16)).map_err(err)?;
        let stride = series.visits.len().div_ceil(MAX_VISIT_LABELS).max(1);
        let labels: Vec<String> = series
            .visits
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let label = v
                    .measured_on
                    .clone()
                    .or_else(|| v.day_label.clone())
                    .unwrap_or_else(|| format!("visit {}", k + 1));
                if k % stride == 0 {
                    label
                } else {
                    String::new()
                }
            })
            .collect();
        for (row, name) in root.split_evenly((names.len(), 1)).iter().zip(&names) {
            trend_panel(row, series, *name, &labels)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// One visit of a trend panel.
struct TrendPoint {
    estimate: f64,
    /// The 95 % interval, where the data determine the parameter (at least weakly).
    interval: Option<[f64; 2]>,
    converged: bool,
    conventional: Option<f64>,
    /// A resolvable change from the visit before: up (P(increase) > 0.975) or down.
    change_up: Option<bool>,
}

/// The panel of parameter `name` in `row`, with `labels` under the visits.
fn trend_panel(
    row: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    series: &Series,
    name: ParamName,
    labels: &[String],
) -> Result<(), PlotError> {
    let points = trend_points(series, name);
    let n = points.len();
    let (lo, hi) = bounds(
        points
            .iter()
            .flat_map(|p| {
                let [a, b] = p.interval.unwrap_or([p.estimate; 2]);
                [p.estimate, a, b]
            })
            .chain(points.iter().filter_map(|p| p.conventional))
            .filter(|v| v.is_finite()),
    );
    let (panel, legend_area) = row.split_horizontally(700);
    let mut chart = ChartBuilder::on(&panel)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(64)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let k = x.round();
            if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < labels.len() {
                labels[k as usize].clone()
            } else {
                String::new()
            }
        })
        .y_desc(format!("{} ({})", name, name.unit()))
        .draw()
        .map_err(err)?;
    draw_trend_estimates(&mut chart, &points)?;
    draw_trend_marks(&mut chart, &points)?;
    side_legend(&legend_area, &trend_legend(name, &points))
}

/// The visits of `series` as points of parameter `name`'s trend, each with its change
/// from the visit before where that change is resolvable.
fn trend_points(series: &Series, name: ParamName) -> Vec<TrendPoint> {
    let consecutive = crate::analysis::tracking::changes(series).consecutive;
    let change_up = |k: usize| -> Option<bool> {
        let c = consecutive.get(k.checked_sub(1)?)?.parameters.get(&name)?;
        c.resolvable
            .then_some(c.probability_increase?)
            .map(|p| p > 0.5)
    };
    series
        .visits
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let u = v.fit.uncertainty.get(&name);
            TrendPoint {
                estimate: v.fit.params.get(&name).copied().unwrap_or(f64::NAN),
                interval: u
                    .filter(|u| u.determination != Determination::NotDetermined)
                    .and_then(|u| u.ci95),
                converged: v.fit.converged,
                conventional: v.fit.conventional.get(&name).copied(),
                change_up: change_up(k),
            }
        })
        .collect()
}

/// The estimates of a trend panel, visit k at x = k: the 95 % intervals as bars, the
/// estimates joined by a line, each a dot (filled where the data determine it, hollow
/// where they do not).
fn draw_trend_estimates<DB: DrawingBackend>(
    chart: &mut LinearChart<'_, DB>,
    points: &[TrendPoint],
) -> Result<(), PlotError> {
    let at = |k: usize, p: &TrendPoint| (k as f64, p.estimate);
    chart
        .draw_series(points.iter().enumerate().filter_map(|(k, p)| {
            let [a, b] = p.interval?;
            Some(ErrorBar::new_vertical(
                k as f64,
                a,
                p.estimate,
                b,
                FITTED.filled(),
                10,
            ))
        }))
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            points.iter().enumerate().map(|(k, p)| at(k, p)),
            FITTED.stroke_width(1),
        ))
        .map_err(err)?;
    chart
        .draw_series(points.iter().enumerate().map(|(k, p)| {
            let style = if p.interval.is_some() {
                FITTED.filled()
            } else {
                FITTED.stroke_width(2)
            };
            Circle::new(at(k, p), 4, style)
        }))
        .map_err(err)?;
    Ok(())
}

/// The marks beside a trend panel's estimates: a cross for a fit that did not converge,
/// ▲ or ▼ for a resolvable change from the visit before, and a triangle at the
/// conventional estimate where there is one.
fn draw_trend_marks<DB: DrawingBackend>(
    chart: &mut LinearChart<'_, DB>,
    points: &[TrendPoint],
) -> Result<(), PlotError> {
    chart
        .draw_series(
            points
                .iter()
                .enumerate()
                .filter(|(_, p)| !p.converged)
                .map(|(k, p)| {
                    Cross::new((k as f64 - 0.15, p.estimate), 7, MEASURED.stroke_width(2))
                }),
        )
        .map_err(err)?;
    chart
        .draw_series(points.iter().enumerate().filter_map(|(k, p)| {
            let mark = if p.change_up? { "▲" } else { "▼" };
            Some(Text::new(
                mark,
                (k as f64 + 0.08, p.estimate),
                ("sans-serif", 14).into_font().color(&FITTED),
            ))
        }))
        .map_err(err)?;
    if points.iter().any(|p| p.conventional.is_some()) {
        chart
            .draw_series(points.iter().enumerate().filter_map(|(k, p)| {
                p.conventional
                    .map(|c| TriangleMarker::new((k as f64 + 0.12, c), 6, CONVENTIONAL.filled()))
            }))
            .map_err(err)?;
    }
    Ok(())
}

/// The legend of parameter `name`'s trend panel: the estimate, how many visits the data
/// do not determine it at (if any), and the conventional estimate (if any).
fn trend_legend(name: ParamName, points: &[TrendPoint]) -> Vec<(String, RGBColor, bool)> {
    let n = points.len();
    let undetermined = points.iter().filter(|p| p.interval.is_none()).count();
    let mut entries = vec![(format!("{name} estimate"), FITTED, false)];
    if undetermined > 0 {
        entries.push((
            format!("{undetermined} of {n} not determined (assumed)"),
            FITTED,
            false,
        ));
    }
    if points.iter().any(|p| p.conventional.is_some()) {
        entries.push((format!("{name} conventional"), CONVENTIONAL, true));
    }
    entries
}

/// One panel per profiled parameter: the cost above its minimum along the profile, the
/// 95 % threshold as a horizontal line, the estimate as a dot, and the verdict in the
/// panel's caption.
pub fn profiles_plot(profiles: &Profiles) -> Result<String, PlotError> {
    let n = profiles.parameters.len();
    if n == 0 {
        return Err(PlotError("no profiled parameter".into()));
    }
    let rows = n.div_ceil(2);
    let delta = profiles.threshold - profiles.reference_cost;
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (900, 60 + 260 * rows as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let title = format!(
            "profile likelihoods: cost above its minimum (blue: 95 % threshold {delta:.3e})"
        );
        let root = root.titled(&title, ("sans-serif", 18)).map_err(err)?;
        for (panel, p) in root
            .split_evenly((rows, 2))
            .iter()
            .zip(&profiles.parameters)
        {
            let points: Vec<(f64, f64)> = p
                .points
                .iter()
                .filter_map(|q| q.cost.map(|c| (q.value, c - profiles.reference_cost)))
                .collect();
            // Show up to four thresholds, and the values where the profile is that low
            // with one point beyond on each side: the shape near the interval matters.
            let y_cap = 4.0 * delta;
            let shown = low_part(&points, y_cap);
            let (x_lo, x_hi) = bounds(shown.iter().map(|q| q.0));
            let y_hi = shown.iter().map(|q| q.1).fold(delta, f64::max).min(y_cap) * 1.08;
            let mut chart = ChartBuilder::on(panel)
                .caption(profile_caption(p), ("sans-serif", 13))
                .margin(10)
                .x_label_area_size(28)
                .y_label_area_size(64)
                .build_cartesian_2d(x_lo..x_hi, 0.0..y_hi.max(f64::MIN_POSITIVE))
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(format!("{}", p.name))
                .y_desc("Δ cost")
                .y_label_formatter(&|y| format!("{y:.1e}"))
                .draw()
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    shown.iter().map(|&(x, y)| (x, y.min(y_hi))),
                    FITTED.stroke_width(2),
                ))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    [(x_lo, delta), (x_hi, delta)],
                    CONVENTIONAL.stroke_width(1),
                ))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p.estimate, 0.0),
                    4,
                    MEASURED.filled(),
                )))
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// The stretch of a profile's `points` (value, cost above the minimum) where the cost is
/// at most `y_cap`, with one point beyond on each side; the whole profile if no point is
/// that low.
fn low_part(points: &[(f64, f64)], y_cap: f64) -> &[(f64, f64)] {
    let low: Vec<usize> = (0..points.len())
        .filter(|&k| points[k].1 <= y_cap)
        .collect();
    let (first, last) = match (low.first(), low.last()) {
        (Some(&a), Some(&b)) => (a.saturating_sub(1), (b + 1).min(points.len() - 1)),
        _ => (0, points.len().saturating_sub(1)),
    };
    &points[first..=last]
}

/// A profile panel's caption: the parameter and its unit, the profile's verdict, the
/// determination and the 95 % interval.
fn profile_caption(p: &crate::fit::profile::ParameterProfile) -> String {
    let verdict = serde_json::to_value(p.identifiability)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    let label = serde_json::to_value(p.determination)
        .ok()
        .and_then(|v| v.as_str().map(|s| s.replace('_', " ")))
        .unwrap_or_default();
    format!(
        "{} ({}): {verdict}, {label}, 95 % [{:.4}, {:.4}]",
        p.name,
        p.name.unit(),
        p.ci95[0],
        p.ci95[1]
    )
}

/// Nine distinguishable colours for parameters.
const PARAMETER_COLOURS: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];

/// An SSRM study as grouped bars: for each subset (most parameters left), the MAPE of
/// each estimated parameter on a log scale, parameters in ranking order.
pub fn ssrm_plot(report: &super::ssrm::SsrmReport) -> Result<String, PlotError> {
    let names = &report.setup.ranking;
    let (bottom, top) = mape_axis(report);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (980, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let title = format!(
            "SSRM, scenario {:?}: MAPE of the kept fits ({} starts per subset)",
            report.setup.scenario, report.setup.starts
        );
        let root = root.titled(&title, ("sans-serif", 18)).map_err(err)?;
        let (plot, legend) = root.split_horizontally(840);
        let groups = report.subsets.len();
        let mut chart = ChartBuilder::on(&plot)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..groups as f64, (bottom..top).log_scale())
            .map_err(err)?;
        let labels: Vec<String> = report
            .subsets
            .iter()
            .map(|s| format!("{} free", s.free.len()))
            .collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            // Labels every half unit, written only at the middle of each group.
            .x_labels(2 * groups + 1)
            .x_label_formatter(&|x| {
                let half = (2.0 * x).round() as usize;
                if half % 2 == 1 {
                    labels.get(half / 2).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc("MAPE (%)")
            .y_label_formatter(&|y| format!("{y:.0e}"))
            .draw()
            .map_err(err)?;
        let slot = 0.8 / names.len() as f64;
        for (g, subset) in report.subsets.iter().enumerate() {
            for (k, name) in names.iter().enumerate() {
                let Some(p) = subset.parameters.iter().find(|p| p.name == *name) else {
                    continue;
                };
                let x0 = g as f64 + 0.1 + k as f64 * slot;
                let colour = PARAMETER_COLOURS[k % PARAMETER_COLOURS.len()];
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x0, bottom), (x0 + 0.9 * slot, p.mape.max(MAPE_FLOOR))],
                        colour.filled(),
                    )))
                    .map_err(err)?;
            }
        }
        side_legend(&legend, &parameter_legend(names))?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// The lowest MAPE (%) an SSRM bar shows, so that an exact fit stays on the log axis.
const MAPE_FLOOR: f64 = 1e-12;

/// The MAPE axis (%) of an SSRM picture: from a third of the lowest bar to three times
/// the highest, the bars at least [`MAPE_FLOOR`].
fn mape_axis(report: &super::ssrm::SsrmReport) -> (f64, f64) {
    let values: Vec<f64> = report
        .subsets
        .iter()
        .flat_map(|s| s.parameters.iter().map(|p| p.mape.max(MAPE_FLOOR)))
        .collect();
    let top = values.iter().copied().fold(MAPE_FLOOR, f64::max) * 3.0;
    let bottom = values.iter().copied().fold(top, f64::min) / 3.0;
    (bottom, top)
}

/// The legend of parameters `names`, each in its colour of [`PARAMETER_COLOURS`].
fn parameter_legend(names: &[ParamName]) -> Vec<(String, RGBColor, bool)> {
    names
        .iter()
        .enumerate()
        .map(|(k, n)| {
            (
                n.as_str().to_string(),
                PARAMETER_COLOURS[k % PARAMETER_COLOURS.len()],
                false,
            )
        })
        .collect()
}

/// A parameter's value in its box's coordinate (ln θ on a log box), where the uniform
/// prior is flat.
fn box_axis(p: &crate::posterior::ParameterPosterior, v: f64) -> f64 {
    if p.log_scale { v.ln() } else { v }
}

/// Counts of the `j`-th values of `draws`, in `p`'s box coordinate, in `bins` equal bins
/// of `width` from `lo` (values outside go to the end bins).
fn box_histogram(
    p: &crate::posterior::ParameterPosterior,
    j: usize,
    draws: &[Vec<f64>],
    (lo, width): (f64, f64),
    bins: usize,
) -> Vec<usize> {
    let mut counts = vec![0usize; bins];
    for d in draws {
        let k = ((box_axis(p, d[j]) - lo) / width)
            .floor()
            .clamp(0.0, (bins - 1) as f64);
        counts[k as usize] += 1;
    }
    counts
}

/// The posterior of a visit, in three parts: the posterior predictive waveforms (the
/// measured pressure and flow over the 50 % and 95 % bands of the model's waveforms at
/// the draws), the marginals (per free parameter a histogram of its draws over the box,
/// its median and 95 % credible interval, its label and R̂), and a corner plot (every
/// pair of parameters' draws, in the boxes' coordinates). The title says whether the
/// run is reliable and, if not, why.
pub fn posterior_plot(posterior: &crate::posterior::Posterior) -> Result<String, PlotError> {
    let n = posterior.parameters.len();
    if n == 0 {
        return Err(PlotError("no sampled parameter".into()));
    }
    let rows = n.div_ceil(2);
    let sampler = &posterior.sampler;
    let predictive_height = if posterior.predictive.is_some() {
        280
    } else {
        0
    };
    let marginal_height = 240 * rows as u32;
    let corner_height = 900;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(
            &mut svg,
            (
                900,
                40 + predictive_height + marginal_height + corner_height,
            ),
        )
        .into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let verdict = if sampler.reliable {
            "reliable".to_string()
        } else {
            format!("NOT RELIABLE: {}", sampler.problems.join("; "))
        };
        let title = format!(
            "posterior: {} chains x {} draws, seed {}, {verdict}",
            sampler.chains, sampler.draws, posterior.draws.seed
        );
        let root = root.titled(&title, ("sans-serif", 13)).map_err(err)?;
        let (top, corner) = root.split_vertically(predictive_height + marginal_height);
        let (predictive, marginals) = top.split_vertically(predictive_height);
        if let Some(bands) = &posterior.predictive {
            predictive_panels(&predictive, bands)?;
        }
        marginal_panels(&marginals, posterior, rows)?;
        corner_panels(&corner, posterior)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Pressure and flow: the measured samples over the model's 50 % and 95 % bands and
/// median at the posterior draws.
fn predictive_panels<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    bands: &crate::posterior::predictive::PredictiveBands,
) -> Result<(), PlotError> {
    let panels = area.split_evenly((1, 2));
    for (panel, (band, name)) in panels.iter().zip([
        (&bands.pressure, "pressure (mmHg)"),
        (&bands.flow, "flow (mL/s)"),
    ]) {
        let t = &bands.t;
        let (t0, t1) = bounds(t.iter().copied());
        let (y0, y1) = bounds(
            band.measured
                .iter()
                .chain(&band.quantiles[0])
                .chain(&band.quantiles[4])
                .copied(),
        );
        let caption = format!(
            "{name}: measured (dots); model median, 50 % and 95 % bands ({} draws)",
            bands.draws
        );
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 11))
            .margin(10)
            .x_label_area_size(28)
            .y_label_area_size(44)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("t since valve opening (s)")
            .y_labels(5)
            .draw()
            .map_err(err)?;
        for (outer, inner, shade) in [(0, 4, 0.18), (1, 3, 0.35)] {
            let polygon: Vec<(f64, f64)> = t
                .iter()
                .zip(&band.quantiles[inner])
                .map(|(t, v)| (*t, *v))
                .chain(
                    t.iter()
                        .zip(&band.quantiles[outer])
                        .rev()
                        .map(|(t, v)| (*t, *v)),
                )
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(polygon, FITTED.mix(shade))))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(
                t.iter().zip(&band.quantiles[2]).map(|(t, v)| (*t, *v)),
                FITTED.stroke_width(1),
            ))
            .map_err(err)?;
        chart
            .draw_series(
                t.iter()
                    .zip(&band.measured)
                    .map(|(t, v)| Circle::new((*t, *v), 2, MEASURED.filled())),
            )
            .map_err(err)?;
    }
    Ok(())
}

/// One histogram panel per free parameter over its box, with the median, the 95 %
/// credible interval, the label and R̂ in the caption.
fn marginal_panels<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    posterior: &crate::posterior::Posterior,
    rows: usize,
) -> Result<(), PlotError> {
    for (j, (panel, p)) in area
        .split_evenly((rows, 2))
        .iter()
        .zip(&posterior.parameters)
        .enumerate()
    {
        let bins = 40;
        let (lo, hi) = (box_axis(p, p.bounds[0]), box_axis(p, p.bounds[1]));
        let width = (hi - lo) / bins as f64;
        let counts = box_histogram(p, j, &posterior.draws.values, (lo, width), bins);
        let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
        let label = serde_json::to_value(p.determination)
            .ok()
            .and_then(|v| v.as_str().map(|s| s.replace('_', " ")))
            .unwrap_or_default();
        let r_hat = p
            .diagnostics
            .map(|d| format!("R̂ {:.3}", d.r_hat))
            .unwrap_or_else(|| "R̂ not judged".into());
        let caption = format!(
            "{} ({}): {label}, median {:.4}, 95 % [{:.4}, {:.4}], contraction {:.2}, {r_hat}",
            p.name,
            p.name.unit(),
            p.median,
            p.ci95[0],
            p.ci95[1],
            p.contraction
        );
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 11))
            .margin(10)
            .x_label_area_size(28)
            .y_label_area_size(40)
            .build_cartesian_2d(lo..hi, 0.0..top)
            .map_err(err)?;
        let log = p.log_scale;
        chart
            .configure_mesh()
            .x_desc(format!(
                "{} (draws over the box{}; red: median and 95 % credible interval)",
                p.name,
                if log { ", log axis" } else { "" }
            ))
            .x_labels(6)
            .x_label_formatter(&|x| {
                let v = if log { x.exp() } else { *x };
                format!("{v:.3}")
            })
            .y_labels(3)
            .draw()
            .map_err(err)?;
        chart
            .draw_series(counts.iter().enumerate().map(|(k, &count)| {
                let x0 = lo + k as f64 * width;
                Rectangle::new(
                    [(x0, 0.0), (x0 + width, count as f64)],
                    MEASURED.mix(0.35).filled(),
                )
            }))
            .map_err(err)?;
        for (v, stroke) in [(p.ci95[0], 1), (p.median, 2), (p.ci95[1], 1)] {
            let x = box_axis(p, v);
            chart
                .draw_series(LineSeries::new(
                    [(x, 0.0), (x, top)],
                    FITTED.stroke_width(stroke),
                ))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// Draws shown in each scatter panel of the corner plot, at most.
const CORNER_POINTS: usize = 250;

/// The corner plot: below the diagonal every pair's draws (at most [`CORNER_POINTS`],
/// evenly thinned), each axis over the range of
/// its draws (in the box's coordinate); on the diagonal each parameter's histogram.
fn corner_panels<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    posterior: &crate::posterior::Posterior,
) -> Result<(), PlotError> {
    let parameters = &posterior.parameters;
    let n = parameters.len();
    let draws = &posterior.draws.values;
    // At most CORNER_POINTS points per panel keeps the picture a few hundred kB.
    let step = draws.len().div_ceil(CORNER_POINTS).max(1);
    let ranges: Vec<(f64, f64)> = parameters
        .iter()
        .enumerate()
        .map(|(j, p)| bounds(draws.iter().map(|d| box_axis(p, d[j]))))
        .collect();
    let cells = area.split_evenly((n, n));
    for row in 0..n {
        for column in 0..=row {
            let cell = &cells[row * n + column];
            let (x0, x1) = ranges[column];
            let (px, py) = (&parameters[column], &parameters[row]);
            let x_label = if row + 1 == n { 22 } else { 0 };
            let y_label = if column == 0 { 46 } else { 0 };
            if row == column {
                corner_histogram(cell, px, column, draws, (x0, x1), (x_label, y_label))?;
                continue;
            }
            let (y0, y1) = ranges[row];
            let mut chart = ChartBuilder::on(cell)
                .margin(3)
                .x_label_area_size(x_label)
                .y_label_area_size(y_label)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(err)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_labels(2)
                .y_labels(2)
                .x_label_formatter(&|x| corner_label(px, *x))
                .y_label_formatter(&|y| corner_label(py, *y))
                .draw()
                .map_err(err)?;
            chart
                .draw_series(draws.iter().step_by(step).map(|d| {
                    Circle::new(
                        (box_axis(px, d[column]), box_axis(py, d[row])),
                        1,
                        FITTED.mix(0.3).filled(),
                    )
                }))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// The corner plot's diagonal cell of parameter `p`, the `j`-th of the `draws`: the
/// histogram of its draws in 20 bins over `range` (the box's coordinate), named above,
/// with `label_areas` (x, y; px) for the tick labels.
fn corner_histogram<DB: DrawingBackend>(
    cell: &DrawingArea<DB, plotters::coord::Shift>,
    p: &crate::posterior::ParameterPosterior,
    j: usize,
    draws: &[Vec<f64>],
    (x0, x1): (f64, f64),
    (x_label, y_label): (i32, i32),
) -> Result<(), PlotError> {
    let bins = 20;
    let edges = (x0, (x1 - x0) / bins as f64);
    let counts = box_histogram(p, j, draws, edges, bins);
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.15;
    let mut chart = ChartBuilder::on(cell)
        .caption(p.name.as_str(), ("sans-serif", 11))
        .margin(3)
        .x_label_area_size(x_label)
        .y_label_area_size(y_label)
        .build_cartesian_2d(x0..x1, 0.0..top)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(2)
        .y_labels(0)
        .x_label_formatter(&|x| corner_label(p, *x))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(counts.iter().enumerate().map(|(k, &count)| {
            let a = edges.0 + k as f64 * edges.1;
            Rectangle::new(
                [(a, 0.0), (a + edges.1, count as f64)],
                MEASURED.mix(0.35).filled(),
            )
        }))
        .map_err(err)?;
    Ok(())
}

/// A tick label of the corner plot: the value in the parameter's own unit.
fn corner_label(p: &crate::posterior::ParameterPosterior, axis: f64) -> String {
    let v = if p.log_scale { axis.exp() } else { axis };
    format!("{v:.3}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::whatif::{ParamChange, TwinTrust, what_if};
    use crate::model::{Circulation, Params};
    use std::collections::BTreeMap;

    /// Thirty visits of a fit whose C_sv the data do not determine (an interval over the
    /// whole box) and whose R_sys they do.
    fn thirty_visits() -> crate::analysis::tracking::Series {
        let visits: Vec<serde_json::Value> = (0..30)
            .map(|k| {
                let r = 1.0 + 0.01 * k as f64;
                serde_json::json!({
                    "measurement_id": k, "fit_id": k,
                    "measured_on": format!("2026-{:02}-{:02}", 1 + k / 28, 1 + k % 28),
                    "day_label": null, "converged": true,
                    "params": {"r_sys": r, "c_sv": 20.0},
                    "params_bsa_indexed": {},
                    "uncertainty": {
                        "r_sys": {"name": "r_sys", "estimate": r, "bounds": [0.45, 2.963],
                            "at_bound": null, "identifiable": true, "se": 0.01,
                            "relative_se": 0.01, "ci95": [r - 0.02, r + 0.02]},
                        "c_sv": {"name": "c_sv", "estimate": 20.0, "bounds": [1.48, 90.0],
                            "at_bound": null, "identifiable": true, "se": 900.0,
                            "relative_se": 45.0, "ci95": [1.48, 90.0]}
                    },
                    "optimiser_agreement": {}, "conventional": {}
                })
            })
            .collect();
        serde_json::from_value(serde_json::json!({
            "model": "closed", "pressure_kind": "carotid", "visits": visits
        }))
        .unwrap()
    }

    #[test]
    fn a_trend_draws_an_undetermined_parameter_without_bars_and_dates_apart() {
        let series = thirty_visits();
        let c_sv = &series.visits[0].fit.uncertainty[&ParamName::CSv];
        assert_eq!(c_sv.determination, Determination::NotDetermined);
        let svg = trend_plot(&series).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let texts: Vec<&str> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text())
            .map(str::trim)
            .collect();
        // Two panels, each with at most MAX_VISIT_LABELS dates.
        let dates = texts.iter().filter(|t| t.starts_with("2026-")).count();
        assert!(dates <= 2 * MAX_VISIT_LABELS, "{dates} dates");
        assert!(dates >= 2 * 5, "{dates} dates");
        assert!(
            texts.contains(&"30 of 30 not determined (assumed)"),
            "{texts:?}"
        );
        // C_sv's axis spans its estimates, not the box: no tick reaches 80.
        let ticks: Vec<f64> = texts.iter().filter_map(|t| t.parse().ok()).collect();
        assert!(ticks.iter().all(|&v| v < 80.0), "{ticks:?}");
    }

    #[test]
    fn a_trend_marks_the_resolvable_changes_and_only_them() {
        let mut series = thirty_visits();
        // R_sys steps up by 0.2 (z ≈ 14) at visit 10 and down by 0.3 at visit 20; the
        // 0.01 steps between (z ≈ 0.7) and C_sv's (not determined) are not marked.
        for (k, v) in series.visits.iter_mut().enumerate() {
            let shift = if k >= 20 {
                -0.1
            } else if k >= 10 {
                0.2
            } else {
                0.0
            };
            let r = v.fit.params[&ParamName::RSys] + shift;
            v.fit.params.insert(ParamName::RSys, r);
            let u = v.fit.uncertainty.get_mut(&ParamName::RSys).unwrap();
            u.estimate = r;
            u.ci95 = Some([r - 0.02, r + 0.02]);
        }
        let svg = trend_plot(&series).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let marks: Vec<&str> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text())
            .map(str::trim)
            .filter(|t| *t == "▲" || *t == "▼")
            .collect();
        assert_eq!(marks, ["▲", "▼"]);
    }

    #[test]
    fn a_what_if_on_a_doubtful_fit_says_so_in_the_picture() {
        let changes = BTreeMap::from([(ParamName::RSys, ParamChange::Relative(-0.1))]);
        let mut w = what_if(Circulation::Open, &Params::PAPER1_TRUE, &changes, 50).unwrap();
        w.fit = Some(TwinTrust {
            converged: true,
            not_determined: vec![],
            at_bound: vec![],
        });
        assert!(!what_if_plot(&w).unwrap().contains("caution"));
        w.fit = Some(TwinTrust {
            converged: false,
            not_determined: vec![ParamName::CAo],
            at_bound: vec![ParamName::CAo],
        });
        let svg = what_if_plot(&w).unwrap();
        assert!(svg.contains("the fit did not converge") && svg.contains("at a bound: c_ao"));
        assert!(
            svg.contains("not determined by the data (assumed): c_ao"),
            "{svg}"
        );
        w.fit = Some(TwinTrust {
            converged: true,
            not_determined: vec![ParamName::VTot],
            at_bound: vec![],
        });
        assert!(what_if_plot(&w).unwrap().contains("caution"));
    }
}

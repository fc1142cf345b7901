//! The equivalents of the paper's Figures 2–7 (estimate against truth, and
//! estimation error, for M̃, R̃, ω̃) as SVG, and the table of errors and
//! delays at each rate.

use std::fmt::Write as _;
use std::path::Path;

use fleetdiag_fdi::FaultKind;
use plotters::prelude::*;

use crate::paper::{FaultScore, Trace};

/// Symbol and unit of each fault for axis labels.
fn label(kind: FaultKind) -> (&'static str, &'static str) {
    match kind {
        FaultKind::Torque => ("M~", "N·m"),
        FaultKind::Resistance => ("R~", "Ω"),
        FaultKind::SpeedSensor => ("ω~", "rad/s"),
    }
}

/// Figure numbers of the paper: (estimate, error).
pub fn figure_numbers(kind: FaultKind) -> (u32, u32) {
    match kind {
        FaultKind::Torque => (2, 3),
        FaultKind::Resistance => (4, 5),
        FaultKind::SpeedSensor => (6, 7),
    }
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

fn plot(
    path: &Path,
    title: &str,
    y_label: &str,
    t: &[f64],
    series: &[(&str, &[f64], RGBColor)],
) -> Result<(), String> {
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (y0, y1) = range(series.iter().flat_map(|(_, v, _)| v.iter().copied()));
    let t_end = t.last().copied().unwrap_or(1.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("t, s")
        .y_desc(y_label)
        .draw()
        .map_err(|e| e.to_string())?;
    for (name, values, color) in series {
        let color = *color;
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(values.iter().copied()),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Writes the two figures of one fault's run into `dir`; returns their paths.
pub fn write_figures(
    dir: &Path,
    kind: FaultKind,
    rate_hz: f64,
    trace: &Trace,
) -> Result<Vec<String>, String> {
    let (estimate_fig, error_fig) = figure_numbers(kind);
    let (symbol, unit) = label(kind);
    let error: Vec<f64> = trace
        .estimate
        .iter()
        .zip(&trace.truth)
        .map(|(e, t)| e - t)
        .collect();
    let est_path = dir.join(format!("fig{estimate_fig}_{}_estimate.svg", kind.as_str()));
    let err_path = dir.join(format!("fig{error_fig}_{}_error.svg", kind.as_str()));
    plot(
        &est_path,
        &format!("Fig. {estimate_fig}: estimate of {symbol} ({rate_hz} Hz)"),
        &format!("{symbol}, {unit}"),
        &trace.t_s,
        &[
            ("truth", &trace.truth, BLACK),
            ("estimate", &trace.estimate, RED),
        ],
    )?;
    plot(
        &err_path,
        &format!("Fig. {error_fig}: estimation error Δ{symbol} ({rate_hz} Hz)"),
        &format!("Δ{symbol}, {unit}"),
        &trace.t_s,
        &[("estimate − truth", &error, BLUE)],
    )?;
    Ok(vec![
        est_path.display().to_string(),
        err_path.display().to_string(),
    ])
}

/// The table of errors and delays, Markdown.
pub fn table(scores: &[FaultScore]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| fault | rate, Hz | isolated as | detection delay, s | isolation delay, s | max error, % | RMS error, % |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for sc in scores {
        let iso: Vec<&str> = sc.isolated_as.iter().map(|k| k.as_str()).collect();
        let delay = |d: Option<f64>| d.map_or("—".to_string(), |d| format!("{d:.3}"));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.3} | {:.3} |",
            sc.kind.as_str(),
            sc.rate_hz,
            if iso.is_empty() {
                "—".to_string()
            } else {
                iso.join(", ")
            },
            delay(sc.detection_delay_s),
            delay(sc.isolation_delay_s),
            sc.max_error_pct,
            sc.rms_error_pct
        );
    }
    s
}

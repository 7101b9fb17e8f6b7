//! scale.svg: ns per particle-step against particles, log-log, one curve per integrator (the
//! variant implicit solves thin and dashed in their method's colour), one thread.

use super::report::curves;
use super::{Options, Timing};
use crate::bench::plot_style::{draw_curve, method_of, Stroke};
use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

/// A decade-aligned range around `values`.
fn log_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() || !hi.is_finite() {
        return 1.0..10.0;
    }
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
    lo..hi
}

/// Writes scale.svg.
pub fn draw(path: &Path, timings: &[Timing], opts: &Options) -> Result<()> {
    let curves: Vec<(String, Vec<(f64, f64)>)> = curves(timings, opts)
        .into_iter()
        .map(|(name, points)| {
            let per_particle = points.iter().map(|&(n, ns)| (n, ns / n)).collect();
            (name, per_particle)
        })
        .collect();
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let x_range = log_range(curves.iter().flat_map(|c| c.1.iter().map(|p| p.0)));
    let y_range = log_range(curves.iter().flat_map(|c| c.1.iter().map(|p| p.1)));
    // A decade of headroom for the legend, above the costliest curve.
    let y_range = y_range.start..y_range.end * 10.0;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "cloth: cost of a step against size (one thread)",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x_range.log_scale(), y_range.log_scale())
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("particles N")
        .y_desc("ns per particle-step (median)")
        .x_label_formatter(&|v| format!("{v:.0e}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (name, data) in &curves {
        let method =
            method_of(name).ok_or_else(|| anyhow!("no integrator for the curve {name}"))?;
        // A variant solve (linearized, exact curvature) in its method's colour, thin and
        // dashed.
        let stroke = if name.contains(" (") {
            Stroke::Peer
        } else {
            Stroke::Own
        };
        draw_curve(&mut chart, data, method, stroke, name)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

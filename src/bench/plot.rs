//! Work-precision plots: log-log error against wall time and against derivative
//! evaluations, one curve per integrator (particled's, ode_solvers' and the baseline's, drawn
//! as [`plot_style`](super::plot_style) says), as SVG.

use super::measure::Point;
use super::plot_style::{draw_curve, method_of, Stroke};
use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

/// One curve: a solver's measured points, (error, wall seconds, derivative evaluations).
pub struct Curve<'a> {
    pub solver: &'a str,
    pub library: &'a str,
    pub points: Vec<(f64, f64, f64)>,
}

/// The measured (ok, positive-error) points of each solver, in sweep order.
pub fn curves<'a>(points: &'a [Point]) -> Vec<Curve<'a>> {
    let mut out: Vec<Curve> = Vec::new();
    for p in points {
        let Some(wall) = p.wall else { continue };
        if !(p.is_ok() && p.final_error > 0.0 && p.final_error.is_finite()) {
            continue;
        }
        let xy = (p.final_error, wall.median, p.deriv_evals.max(1) as f64);
        match out.iter_mut().find(|c| c.solver == p.solver) {
            Some(c) => c.points.push(xy),
            None => out.push(Curve {
                solver: &p.solver,
                library: p.library,
                points: vec![xy],
            }),
        }
    }
    out
}

fn log_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return 1e-3..1.0;
    }
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
    lo..hi
}

/// Writes `work_precision_<scene>.svg`: two panels, error (x) against wall time and
/// against derivative evaluations (y), log-log.
pub fn work_precision(path: &Path, scene: &str, points: &[Point]) -> Result<()> {
    let curves = curves(points);
    let root = SVGBackend::new(path, (1200, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let panels = root.split_evenly((1, 2));
    let x_range = log_range(curves.iter().flat_map(|c| c.points.iter().map(|p| p.0)));
    for (k, panel) in panels.iter().enumerate() {
        let cost = |p: &(f64, f64, f64)| if k == 0 { p.1 } else { p.2 };
        let y_range = log_range(curves.iter().flat_map(|c| c.points.iter().map(cost)));
        let (caption, y_desc) = if k == 0 {
            (format!("{scene}: wall time"), "wall time (s, median)")
        } else {
            (
                format!("{scene}: derivative evaluations"),
                "derivative evaluations",
            )
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x_range.clone().log_scale(), y_range.log_scale())
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("final error (RMS, m)")
            .y_desc(y_desc)
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for c in &curves {
            let method = method_of(c.solver)
                .ok_or_else(|| anyhow!("no integrator for the curve {}", c.solver))?;
            // particled's curves solid and thick; ode_solvers' dashed and the baseline's
            // dotted, thin, in the same method's colour.
            let stroke = match c.library {
                "particled" => Stroke::Own,
                super::tax::LIBRARY => Stroke::Baseline,
                _ => Stroke::Peer,
            };
            let data: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, cost(p))).collect();
            draw_curve(&mut chart, &data, method, stroke, c.solver)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

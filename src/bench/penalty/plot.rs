//! The largest step that holds against k, per method.

use super::experiment::{Bound, Case, Experiment, Row, H_CAP};
use crate::bench::plot_style::{draw_curve, draw_guide, Stroke};
use crate::sim::Method;
use plotters::prelude::*;
use std::path::Path;

pub fn draw(path: &Path, exp: &Experiment, table: &[(Case, Vec<Row>)]) -> anyhow::Result<()> {
    let mut ks: Vec<f64> = table.iter().map(|(c, _)| c.k()).collect();
    ks.sort_by(f64::total_cmp);
    ks.dedup();
    let (k_lo, k_hi) = (ks[0] / 2.0, ks[ks.len() - 1] * 2.0);
    let points = |m: usize| -> Vec<(f64, f64)> {
        let mut p: Vec<(f64, f64)> = table
            .iter()
            .filter_map(|(c, rows)| match rows[m].bound {
                Some(Bound::At(h)) | Some(Bound::AtLeast(h)) => Some((c.k(), h)),
                _ => None,
            })
            .collect();
        p.sort_by(|a, b| a.0.total_cmp(&b.0));
        p.dedup_by(|a, b| a.0 == b.0);
        p
    };
    let h_min = (0..Method::ALL.len())
        .flat_map(points)
        .map(|(_, h)| h)
        .fold(f64::INFINITY, f64::min)
        .min(2.0 / exp.rate(k_hi));
    let (h_lo, h_hi) = (h_min / 3.0, H_CAP * 3.0);
    let root = SVGBackend::new(path, (900, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "particle-on-line: largest step that holds one second, against k",
            ("sans-serif", 18),
        )
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d((k_lo..k_hi).log_scale(), (h_lo..h_hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("penalty stiffness k = f_max / eps (N/m)")
        .y_desc("largest step h (s)")
        .x_label_formatter(&|v| format!("{v:.0e}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()?;
    for (c, stroke) in [(2.0, Stroke::Own), (2.8284, Stroke::Baseline)] {
        let line: Vec<(f64, f64)> = (0..=100)
            .map(|i| k_lo * (k_hi / k_lo).powf(i as f64 / 100.0))
            .map(|k| (k, c / exp.rate(k)))
            .collect();
        draw_guide(&mut chart, &line, stroke, &format!("h = {c} / w"))?;
    }
    for (m, method) in Method::ALL.iter().enumerate() {
        if method.is_adaptive() {
            continue;
        }
        let p = points(m);
        let capped = table
            .iter()
            .any(|(_, rows)| matches!(rows[m].bound, Some(Bound::AtLeast(_))));
        let label = if capped {
            format!("{method} (holds at the {} s cap)", H_CAP)
        } else {
            method.to_string()
        };
        draw_curve(&mut chart, &p, *method, Stroke::Own, &label)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerLeft)
        .draw()?;
    root.present()?;
    Ok(())
}

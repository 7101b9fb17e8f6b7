//! The maps as SVG: one panel per method, cells coloured by class, the limits as lines.

use super::map::{Bound, Cell, Class};
use super::mode::{theoretical_limit, theoretical_onset, Limit, Mode, H_RANGE};
use crate::bench::plot_style::okabe_ito::{SKY_BLUE, VERMILLION, YELLOW};
use crate::sim::Method;
use plotters::prelude::*;
use std::path::Path;

// Okabe-Ito's, apart in hue and lightness for every common colour-vision deficiency (the
// yellow fills cells between the others, never a line on white).
const STABLE: RGBColor = SKY_BLUE;
const OSCILLATING: RGBColor = YELLOW;
const EXPLODING: RGBColor = VERMILLION;

fn colour(class: Class) -> RGBColor {
    match class {
        Class::Stable => STABLE,
        Class::Oscillating => OSCILLATING,
        Class::Exploding => EXPLODING,
    }
}

/// Cell edges: the geometric midpoints of log-spaced points, and half a step past each end.
fn edges(points: &[f64]) -> Vec<f64> {
    let n = points.len();
    let half = (points[n - 1] / points[0]).powf(0.5 / (n - 1) as f64);
    let mut e = Vec::with_capacity(n + 1);
    e.push(points[0] / half);
    e.extend(points.windows(2).map(|w| (w[0] * w[1]).sqrt()));
    e.push(points[n - 1] * half);
    e
}

/// Points (k, c / w(k)) of the line h w = c inside the map.
fn limit_line(mode: Mode, c: f64, k: (f64, f64), h: (f64, f64)) -> Vec<(f64, f64)> {
    (0..=200)
        .map(|i| k.0 * (k.1 / k.0).powf(i as f64 / 200.0))
        .map(|kk| (kk, c / mode.rate(kk)))
        .filter(|&(_, hh)| hh >= h.0 && hh <= h.1)
        .collect()
}

pub fn draw(
    path: &Path,
    mode: Mode,
    ks: &[f64],
    hs: &[f64],
    panels: &[(Method, Vec<Cell>, Bound)],
) -> anyhow::Result<()> {
    let cols = 3;
    let rows = panels.len().div_ceil(cols).max(1);
    let root = SVGBackend::new(path, (1260, 60 + 400 * rows as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = format!(
        "stability_{}: sky blue stable, yellow oscillating, vermillion exploding; \
         black: theoretical limit h = c / w, grey: oscillation onset h = 1 / w",
        mode.name()
    );
    let root = root.titled(&title, ("sans-serif", 17))?;
    let (k_label, _, _) = mode.k_axis();
    let ke = edges(ks);
    let he = edges(hs);
    let k_span = (ke[0], ke[ke.len() - 1]);
    let h_span = (he[0].max(H_RANGE.0 / 2.0), he[he.len() - 1]);
    for (area, (method, cells, _)) in root.split_evenly((rows, cols)).iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(method.name(), ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(58)
            .build_cartesian_2d(
                (k_span.0..k_span.1).log_scale(),
                (h_span.0..h_span.1).log_scale(),
            )?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(k_label)
            .y_desc("step h (s)")
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()?;
        let n_h = hs.len();
        chart.draw_series(cells.iter().enumerate().map(|(idx, cell)| {
            let (i, j) = (idx / n_h, idx % n_h);
            Rectangle::new(
                [(ke[i], he[j]), (ke[i + 1], he[j + 1])],
                colour(cell.class).filled(),
            )
        }))?;
        let mut labelled = false;
        if let Limit::At(c) = theoretical_limit(*method, mode) {
            let line = limit_line(mode, c, k_span, h_span);
            chart
                .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))?
                .label(format!("h w = {c}"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK));
            labelled = true;
        }
        if let Some(c) = theoretical_onset(*method, mode) {
            let line = limit_line(mode, c, k_span, h_span);
            let grey = RGBColor(90, 90, 90);
            chart
                .draw_series(LineSeries::new(line, grey.stroke_width(1)))?
                .label(format!("h w = {c}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey));
        }
        if labelled {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .position(SeriesLabelPosition::UpperRight)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

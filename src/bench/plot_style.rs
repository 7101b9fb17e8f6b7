//! How every figure of the bench draws an integrator, in one place: each method has one
//! colour of the Okabe-Ito palette (told apart with any common colour-vision deficiency) and
//! one marker, the same in every plot. A curve's stroke says whose it is: particled's own
//! solid and thick with filled markers; a peer's of the same method (ode_solvers', a
//! variant solve) in the same hue, thin and dashed, the baseline's thin and dotted, both with
//! hollow markers. Yellow, faint on white, is only ever drawn with a dark edge.

use crate::sim::Method;
use anyhow::{anyhow, Result};
use plotters::chart::SeriesAnno;
use plotters::coord::CoordTranslate;
use plotters::element::{Drawable, PointCollection};
use plotters::prelude::*;
use plotters_backend::{BackendCoord, DrawingErrorKind};

/// Okabe and Ito's palette, by their names.
pub mod okabe_ito {
    use plotters::style::RGBColor;

    pub const BLACK: RGBColor = RGBColor(0x00, 0x00, 0x00);
    pub const ORANGE: RGBColor = RGBColor(0xE6, 0x9F, 0x00);
    pub const SKY_BLUE: RGBColor = RGBColor(0x56, 0xB4, 0xE9);
    pub const BLUISH_GREEN: RGBColor = RGBColor(0x00, 0x9E, 0x73);
    pub const YELLOW: RGBColor = RGBColor(0xF0, 0xE4, 0x42);
    pub const BLUE: RGBColor = RGBColor(0x00, 0x72, 0xB2);
    pub const VERMILLION: RGBColor = RGBColor(0xD5, 0x5E, 0x00);
    pub const REDDISH_PURPLE: RGBColor = RGBColor(0xCC, 0x79, 0xA7);
    pub const GREY: RGBColor = RGBColor(0x99, 0x99, 0x99);

    /// The palette in Okabe and Ito's order, with the grey R's `palette.colors()` adds.
    pub const ALL: [RGBColor; 9] = [
        BLACK,
        ORANGE,
        SKY_BLUE,
        BLUISH_GREEN,
        YELLOW,
        BLUE,
        VERMILLION,
        REDDISH_PURPLE,
        GREY,
    ];
}

use okabe_ito::{BLUE, BLUISH_GREEN, GREY, ORANGE, REDDISH_PURPLE, SKY_BLUE, VERMILLION, YELLOW};

/// The edge drawn around a colour too light to stand on white by itself.
const EDGE: RGBColor = okabe_ito::BLACK;

/// A marker's shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    Circle,
    Square,
    Diamond,
    TriangleUp,
    TriangleDown,
    Pentagon,
    Plus,
    Cross,
    Star,
}

/// How one method is drawn in every figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Look {
    pub colour: RGBColor,
    pub marker: Marker,
}

/// The colour and marker of `method`: the one place that decides them.
pub fn look(method: Method) -> Look {
    let (colour, marker) = match method {
        Method::Euler => (VERMILLION, Marker::Square),
        Method::SymplecticEuler => (REDDISH_PURPLE, Marker::Diamond),
        Method::Midpoint => (ORANGE, Marker::TriangleDown),
        Method::Rk4 => (BLUE, Marker::Circle),
        Method::Dopri5 => (SKY_BLUE, Marker::TriangleUp),
        Method::Dop853 => (BLUISH_GREEN, Marker::Cross),
        Method::ImplicitEuler => (okabe_ito::BLACK, Marker::Plus),
        Method::Bdf2 => (GREY, Marker::Star),
        Method::Xpbd => (YELLOW, Marker::Pentagon),
    };
    Look { colour, marker }
}

impl Look {
    /// Whether the colour needs a dark edge on white (yellow does).
    pub fn needs_edge(&self) -> bool {
        self.colour == YELLOW
    }
}

/// Whose curve it is, which decides its stroke.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stroke {
    /// particled's own: solid, 2 px, filled markers.
    Own,
    /// A peer of the same method (ode_solvers', a variant solve): dashed, 1 px, hollow.
    Peer,
    /// The baseline, a yardstick: dotted, 1 px, hollow.
    Baseline,
}

impl Stroke {
    fn width(self) -> u32 {
        match self {
            Stroke::Own => 2,
            Stroke::Peer | Stroke::Baseline => 1,
        }
    }

    /// (dash, gap) in pixels; `None` for a solid line.
    fn dashes(self) -> Option<(u32, u32)> {
        match self {
            Stroke::Own => None,
            Stroke::Peer => Some((7, 4)),
            Stroke::Baseline => Some((2, 3)),
        }
    }

    /// Three segments of an 18 px legend line, drawn as this stroke draws.
    fn legend_segments(self) -> [[(i32, i32); 2]; 3] {
        match self {
            Stroke::Own => [[(0, 0), (18, 0)]; 3],
            Stroke::Peer => [[(0, 0), (7, 0)], [(11, 0), (18, 0)], [(11, 0), (18, 0)]],
            Stroke::Baseline => [[(0, 0), (2, 0)], [(8, 0), (10, 0)], [(16, 0), (18, 0)]],
        }
    }
}

/// The marker's outline around (0, 0), in pixels, `r` its radius.
fn outline(marker: Marker, r: f64) -> Vec<(i32, i32)> {
    let polygon = |n: usize, radius: f64, turn: f64| -> Vec<(f64, f64)> {
        (0..n)
            .map(|k| {
                let a = turn + std::f64::consts::TAU * k as f64 / n as f64;
                (radius * a.sin(), -radius * a.cos())
            })
            .collect()
    };
    let arms = |turn: f64| -> Vec<(f64, f64)> {
        // A plus of arm half-width w, as a 12-gon, turned by `turn`.
        let (w, l) = (r * 0.38, r * 1.15);
        let plus = [
            (-w, -l),
            (w, -l),
            (w, -w),
            (l, -w),
            (l, w),
            (w, w),
            (w, l),
            (-w, l),
            (-w, w),
            (-l, w),
            (-l, -w),
            (-w, -w),
        ];
        let (s, c) = turn.sin_cos();
        plus.iter()
            .map(|&(x, y)| (x * c - y * s, x * s + y * c))
            .collect()
    };
    let points = match marker {
        Marker::Circle => polygon(16, r, 0.0),
        Marker::Square => polygon(4, r * 1.25, std::f64::consts::FRAC_PI_4),
        Marker::Diamond => polygon(4, r * 1.3, 0.0),
        Marker::TriangleUp => polygon(3, r * 1.35, 0.0),
        Marker::TriangleDown => polygon(3, r * 1.35, std::f64::consts::PI),
        Marker::Pentagon => polygon(5, r * 1.2, 0.0),
        Marker::Plus => arms(0.0),
        Marker::Cross => arms(std::f64::consts::FRAC_PI_4),
        Marker::Star => {
            let outer = polygon(5, r * 1.4, 0.0);
            let inner = polygon(5, r * 0.6, std::f64::consts::PI / 5.0);
            outer
                .into_iter()
                .zip(inner)
                .flat_map(|(o, i)| [o, i])
                .collect()
        }
    };
    points
        .into_iter()
        .map(|(x, y)| (x.round() as i32, y.round() as i32))
        .collect()
}

/// The marker's (fill, edge) styles.
fn marker_styles(look: Look, stroke: Stroke) -> (ShapeStyle, ShapeStyle) {
    let edge = if look.needs_edge() { EDGE } else { look.colour };
    match stroke {
        Stroke::Own => (look.colour.filled(), edge.stroke_width(1)),
        // Hollow; yellow keeps its fill, a hollow yellow outline being as faint as its line.
        Stroke::Peer | Stroke::Baseline if look.needs_edge() => {
            (look.colour.filled(), edge.stroke_width(1))
        }
        Stroke::Peer | Stroke::Baseline => (WHITE.filled(), edge.stroke_width(1)),
    }
}

/// Marker radius in pixels.
const MARKER: f64 = 4.0;

/// Draws `data` as `method`'s curve with `stroke`, its markers, and its legend entry
/// `label`.
pub fn draw_curve<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    data: &[(f64, f64)],
    method: Method,
    stroke: Stroke,
    label: &str,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate<From = (f64, f64)>,
{
    let look = look(method);
    let width = stroke.width();
    // Yellow runs inside a dark casing, two pixels wider.
    let casing = if look.needs_edge() {
        EDGE.stroke_width(width + 2)
    } else {
        TRANSPARENT.stroke_width(0)
    };
    if look.needs_edge() {
        draw_line(chart, data, casing, stroke)?;
    }
    let style = look.colour.stroke_width(width);
    let (fill, edge) = marker_styles(look, stroke);
    let marker = MarkerShape {
        marker: look.marker,
        centre: (0, 0),
        outline: outline(look.marker, MARKER),
        fill,
        edge,
    };
    let in_legend = MarkerShape {
        centre: (9, 0),
        ..marker.clone()
    };
    let segments = stroke.legend_segments();
    draw_line(chart, data, style, stroke)?
        .label(label)
        .legend(move |(x, y)| {
            let segment = |k: usize| segments[k].to_vec();
            EmptyElement::at((x, y))
                + PathElement::new(vec![(0, 0), (18, 0)], casing)
                + PathElement::new(segment(0), style)
                + PathElement::new(segment(1), style)
                + PathElement::new(segment(2), style)
                + in_legend.clone()
        });
    let area = chart.plotting_area();
    for &p in data {
        area.draw(&(EmptyElement::at(p) + marker.clone()))
            .map_err(|e| anyhow!("{e}"))?;
    }
    Ok(())
}

/// A marker as an element: drawn around the one point it is placed at (`centre`, in pixels
/// from the element it is composed into), a circle round, any other shape as its outline.
#[derive(Clone)]
struct MarkerShape {
    marker: Marker,
    centre: BackendCoord,
    outline: Vec<BackendCoord>,
    fill: ShapeStyle,
    edge: ShapeStyle,
}

impl<'b> PointCollection<'b, BackendCoord> for &'b MarkerShape {
    type Point = &'b BackendCoord;
    type IntoIter = std::iter::Once<&'b BackendCoord>;
    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.centre)
    }
}

impl<DB: DrawingBackend> Drawable<DB> for MarkerShape {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        mut pos: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let Some((x, y)) = pos.next() else {
            return Ok(());
        };
        if self.marker == Marker::Circle {
            let r = MARKER.round() as u32;
            backend.draw_circle((x, y), r, &self.fill, true)?;
            return backend.draw_circle((x, y), r, &self.edge, false);
        }
        let points: Vec<BackendCoord> = self
            .outline
            .iter()
            .map(|&(dx, dy)| (x + dx, y + dy))
            .collect();
        backend.fill_polygon(points.iter().copied(), &self.fill)?;
        backend.draw_path(points.iter().chain(points.first()).copied(), &self.edge)
    }
}

/// The colour of guides (limits, reference slopes): a dark grey that is no method's.
pub const GUIDE: RGBColor = RGBColor(80, 80, 80);

/// Draws a guide through `data`: a thin dark grey line without markers, solid for
/// `Stroke::Own`, dashed or dotted as the others, with its legend entry `label`.
pub fn draw_guide<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    data: &[(f64, f64)],
    stroke: Stroke,
    label: &str,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate<From = (f64, f64)>,
{
    let style = GUIDE.stroke_width(1);
    let segments = stroke.legend_segments();
    draw_line(chart, data, style, stroke)?
        .label(label)
        .legend(move |(x, y)| {
            EmptyElement::at((x, y))
                + PathElement::new(segments[0].to_vec(), style)
                + PathElement::new(segments[1].to_vec(), style)
                + PathElement::new(segments[2].to_vec(), style)
        });
    Ok(())
}

/// The line through `data`, solid or dashed as `stroke` says.
fn draw_line<'c, 'a, DB, CT>(
    chart: &'c mut ChartContext<'a, DB, CT>,
    data: &[(f64, f64)],
    style: ShapeStyle,
    stroke: Stroke,
) -> Result<&'c mut SeriesAnno<'a, DB>>
where
    DB: DrawingBackend,
    CT: CoordTranslate<From = (f64, f64)>,
{
    let drawn = match stroke.dashes() {
        None => chart.draw_series(LineSeries::new(data.iter().copied(), style)),
        Some((dash, gap)) => chart.draw_series(DashedLineSeries::new(
            data.iter().copied(),
            dash,
            gap,
            style,
        )),
    };
    drawn.map_err(|e| anyhow!("{e}"))
}

/// The method a bench curve is of, from its name: particled's are the method's name, or the
/// name and a variant in brackets (`implicit_euler (linearized)`); the baseline's are
/// `baseline <method>`; ode_solvers' `ode_solvers::<Method>` (`ode_solvers::Dopri5`).
pub fn method_of(curve: &str) -> Option<Method> {
    let name = curve.strip_prefix("baseline ").unwrap_or(curve);
    let name = name.strip_prefix("ode_solvers::").unwrap_or(name);
    let name = name.split(" (").next().unwrap_or(name).to_ascii_lowercase();
    name.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every method its own Okabe-Ito colour and its own marker; yellow only with an edge.
    #[test]
    fn each_method_has_its_own_okabe_ito_colour_and_marker() {
        let looks: Vec<Look> = Method::EVERY.iter().map(|&m| look(m)).collect();
        for (i, a) in looks.iter().enumerate() {
            assert!(okabe_ito::ALL.contains(&a.colour), "{:?}", Method::EVERY[i]);
            for (j, b) in looks.iter().enumerate().skip(i + 1) {
                let (m, n) = (Method::EVERY[i], Method::EVERY[j]);
                assert_ne!(a.colour, b.colour, "{m} and {n} share a colour");
                assert_ne!(a.marker, b.marker, "{m} and {n} share a marker");
            }
        }
        // The palette is Okabe and Ito's, by its published hex values.
        let hex: Vec<String> = okabe_ito::ALL
            .iter()
            .map(|c| format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2))
            .collect();
        assert_eq!(
            hex,
            [
                "#000000", "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00",
                "#CC79A7", "#999999"
            ]
        );
        // Pure yellow is never used, and Okabe-Ito's yellow always gets a dark edge: its
        // markers' edge and its line's casing are black.
        for (&m, l) in Method::EVERY.iter().zip(&looks) {
            assert_ne!((l.colour.0, l.colour.1, l.colour.2), (255, 255, 0), "{m}");
            assert_eq!(l.needs_edge(), l.colour == YELLOW, "{m}");
            let (_, edge) = marker_styles(*l, Stroke::Own);
            if l.needs_edge() {
                assert_eq!(edge.color, EDGE.to_rgba(), "{m}");
            }
        }
        // RK4, yellow on white once, is blue.
        assert_eq!(look(Method::Rk4).colour, BLUE);
    }

    #[test]
    fn every_bench_curve_name_finds_its_method() {
        for m in Method::EVERY {
            assert_eq!(method_of(m.name()), Some(m));
            assert_eq!(method_of(&format!("{m} (linearized)")), Some(m));
        }
        for m in crate::bench::tax::METHODS {
            assert_eq!(method_of(crate::bench::tax::solver_name(m)), Some(m));
        }
        #[cfg(feature = "peer")]
        for (solver, m) in crate::bench::peer::Solver::ALL.into_iter().zip([
            Method::Dopri5,
            Method::Dop853,
            Method::Rk4,
        ]) {
            assert_eq!(method_of(solver.name()), Some(m), "{}", solver.name());
        }
        assert_eq!(method_of("leapfrog"), None);
    }

    #[test]
    fn markers_are_closed_shapes_of_their_size() {
        for m in Method::EVERY {
            let shape = outline(look(m).marker, MARKER);
            assert!(shape.len() >= 3, "{m}");
            let reach = shape
                .iter()
                .map(|&(x, y)| x.abs().max(y.abs()))
                .max()
                .unwrap();
            assert!((3..=6).contains(&reach), "{m}: {reach} px");
        }
    }
}

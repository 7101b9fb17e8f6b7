//! The stability maps' section of index.md.

use super::map::{Class, Map, EXCESS_FLIPS, GROWTH_RATE, STEPS, WINDOW};
use super::mode::{theoretical_limit, Limit};
use crate::bench::measure::GUARD_FACTOR;
use std::fmt::Write as _;

fn show_limit(limit: Limit) -> String {
    match limit {
        Limit::At(c) => format!("{c}"),
        Limit::Never => "none: grows for every h".into(),
        Limit::Always => "none: bounded for every h".into(),
        Limit::Unknown => "not stated".into(),
    }
}

/// The index section: what the maps show, and each method's limits, measured and
/// theoretical.
pub(super) fn markdown(maps: &[Map], n: usize) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## Stability maps\n");
    let _ = writeln!(
        s,
        "Each map is a {n} x {n} grid over k and h (both log), one panel per fixed-step \
         integrator; every cell runs the real integrator on the real force objects for \
         {STEPS} steps with the blow-up guard watching. Unit mass. `oscillator`: a penalty \
         force -k x, no damping, eigenvalues +-i w with w = sqrt(k/m), amplitude \
         A = sqrt(k x^2 + m v^2). `decay`: viscous drag -k v, eigenvalue -w with w = k/m, \
         amplitude A = |v|. The adaptive dopri5 and dop853 are not mapped: they pick their \
         own substeps inside every step.\n"
    );
    let _ = writeln!(
        s,
        "- **exploding**: the guard fires (energy factor {GUARD_FACTOR}), a step fails, the \
         state is non-finite, or ln A grows by more than {GROWTH_RATE:e} per step (max of A \
         over the last tenth of the run against the first tenth).\n\
         - **oscillating**: not exploding, and the mode's coordinate (x, or v for the decay) \
         changes sign between steps more often than the exact solution changes sign over \
         the same time, by more than {EXCESS_FLIPS} of the steps.\n\
         - **stable**: neither.\n"
    );
    let _ = writeln!(
        s,
        "The lines on the maps are the theoretical limits h = c / w (and, in grey, the onset \
         of oscillation h = 1 / w for the Euler methods on the decay). The table gives the \
         largest h w that is not exploding, from a bisection on h at w = 100 with the same \
         classification, beside the theoretical constant.\n"
    );
    let _ = writeln!(s, "| method | mode | measured largest h w | theory |");
    let _ = writeln!(s, "|---|---|---|---|");
    for map in maps {
        for (method, _, bound) in &map.panels {
            let _ = writeln!(
                s,
                "| {method} | {} ({} axis) | {} | {} |",
                map.mode.name(),
                map.mode.axis(),
                bound.show(),
                show_limit(theoretical_limit(*method, map.mode)),
            );
        }
    }
    let euler = ((2.0 * GROWTH_RATE).exp() - 1.0).sqrt();
    let midpoint = (4.0 * ((2.0 * GROWTH_RATE).exp() - 1.0)).powf(0.25);
    let _ = writeln!(
        s,
        "\nWhere theory says \"grows for every h\" (euler and midpoint on the oscillator), the \
         measured value is where the growth per step reaches the threshold: \
         (1 + h^2 w^2)^(1/2) for euler gives h w = {euler:.4}, (1 + h^4 w^4 / 4)^(1/2) for \
         midpoint gives h w = {midpoint:.4}. Below it the growth over {STEPS} steps is under \
         a factor {:.2}.\n",
        (GROWTH_RATE * (STEPS - WINDOW) as f64).exp()
    );
    for map in maps {
        let _ = write!(s, "Cells per class, `{}`:", map.mode.name());
        for (method, cells, _) in &map.panels {
            let count = |c: Class| cells.iter().filter(|x| x.class == c).count();
            let _ = write!(
                s,
                " {method} {}/{}/{};",
                count(Class::Stable),
                count(Class::Oscillating),
                count(Class::Exploding)
            );
        }
        let _ = writeln!(
            s,
            " (stable/oscillating/exploding). Map: [stability_{0}.svg](stability_{0}.svg).\n",
            map.mode.name()
        );
    }
    s
}

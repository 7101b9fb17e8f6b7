//! The pure arithmetic of a work-precision report: errors, quantiles, the cost of reaching an
//! error level along a curve, and the ratio of two solvers' costs.

use crate::sim::Vec3;

/// RMS over the free particles of |x_i - r_i| (pinned particles carry no error and would
/// only dilute it). NaN when there is no free particle or a position is not finite.
pub fn rms_error(x: &[Vec3], reference: &[Vec3], pinned: &[bool]) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for ((xi, ri), &p) in x.iter().zip(reference).zip(pinned) {
        if !p {
            sum += (xi - ri).norm_squared();
            n += 1;
        }
    }
    if n == 0 {
        return f64::NAN;
    }
    (sum / n as f64).sqrt()
}

/// RMS of per-sample errors: the time-series error.
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    (values.iter().map(|e| e * e).sum::<f64>() / values.len() as f64).sqrt()
}

/// Median, minimum and maximum of a sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

/// Median (mean of the two middle values for an even count), minimum and maximum; NaNs for
/// an empty sample.
pub fn spread(values: &[f64]) -> Spread {
    if values.is_empty() {
        return Spread {
            median: f64::NAN,
            min: f64::NAN,
            max: f64::NAN,
        };
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    };
    Spread {
        median,
        min: sorted[0],
        max: sorted[n - 1],
    }
}

/// The cost of reaching an error level along one curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reach {
    pub cost: f64,
    /// The curve's cheapest point is already at or below the level, so the cost is that
    /// point's: an upper bound (nothing is extrapolated).
    pub upper_bound: bool,
}

/// The cost at which a curve first reaches `level`. `curve` holds (error, cost) pairs in
/// sweep order, coarse to fine. The first point at or below the level and the point before
/// it are joined by a straight line in log-log, and the cost is read off where that line
/// crosses the level. None when no point reaches the level (or errors are not positive).
pub fn reach(curve: &[(f64, f64)], level: f64) -> Option<Reach> {
    let i = curve
        .iter()
        .position(|&(e, c)| e.is_finite() && c.is_finite() && e <= level)?;
    let (e1, c1) = curve[i];
    if i == 0 {
        return Some(Reach {
            cost: c1,
            upper_bound: true,
        });
    }
    let (e0, c0) = curve[i - 1];
    if !(e0.is_finite() && c0.is_finite()) || e0 <= 0.0 || e1 <= 0.0 || c0 <= 0.0 || c1 <= 0.0 {
        return Some(Reach {
            cost: c1,
            upper_bound: true,
        });
    }
    let (le0, le1, ll) = (e0.ln(), e1.ln(), level.ln());
    let s = if le0 == le1 {
        1.0
    } else {
        (ll - le0) / (le1 - le0)
    };
    let cost = (c0.ln() + s * (c1.ln() - c0.ln())).exp();
    Some(Reach {
        cost,
        upper_bound: false,
    })
}

/// The cheapest of several curves at `level`: (index of the curve, its reach).
pub fn best<'a>(
    curves: impl IntoIterator<Item = &'a [(f64, f64)]>,
    level: f64,
) -> Option<(usize, Reach)> {
    curves
        .into_iter()
        .enumerate()
        .filter_map(|(k, c)| reach(c, level).map(|r| (k, r)))
        .min_by(|a, b| a.1.cost.total_cmp(&b.1.cost))
}

/// How many times ours costs theirs at the same level (below 1, ours is faster), as a
/// [`Reach`]: `upper_bound` when our cost is itself only a bound. None unless both reach the
/// level, and None when their cost is only a bound (their true cost may be anything below
/// it, so the ratio is not known).
pub fn cost_ratio(ours: Option<Reach>, theirs: Option<Reach>) -> Option<Reach> {
    match (ours, theirs) {
        (Some(a), Some(b)) if b.cost > 0.0 && !b.upper_bound => Some(Reach {
            cost: a.cost / b.cost,
            upper_bound: a.upper_bound,
        }),
        _ => None,
    }
}

/// A ratio as a table cell: "0.35", "<= 0.35" for a bound, "-" when unknown.
pub fn ratio_text(ratio: Option<Reach>) -> String {
    match ratio {
        Some(r) if r.upper_bound => format!("<= {:.2}", r.cost),
        Some(r) => format!("{:.2}", r.cost),
        None => "-".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rms_error_skips_pinned_particles() {
        let x = [Vec3::new(3.0, 4.0, 0.0), Vec3::new(9.0, 9.0, 9.0)];
        let r = [Vec3::zeros(), Vec3::zeros()];
        assert_eq!(rms_error(&x, &r, &[false, true]), 5.0);
        // Two free particles with errors 3 and 4: sqrt((9 + 16) / 2).
        let x = [Vec3::new(3.0, 0.0, 0.0), Vec3::new(0.0, 4.0, 0.0)];
        assert_eq!(rms_error(&x, &r, &[false, false]), 12.5f64.sqrt());
    }

    #[test]
    fn spread_of_odd_and_even_samples() {
        let s = spread(&[5.0, 1.0, 3.0, 9.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (3.0, 1.0, 9.0));
        let s = spread(&[4.0, 1.0, 3.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (2.5, 1.0, 4.0));
        assert!(spread(&[]).median.is_nan());
    }

    #[test]
    fn reach_interpolates_in_log_log() {
        // error = 1 / cost^2: from (1e-2, 10) to (1e-4, 100) the level 1e-3 lies halfway in
        // log error, so the cost is 10^1.5.
        let curve = [(1.0, 1.0), (1e-2, 10.0), (1e-4, 100.0)];
        let r = reach(&curve, 1e-3).unwrap();
        assert!(!r.upper_bound);
        assert!((r.cost - 10f64.powf(1.5)).abs() < 1e-9 * r.cost);
        // A level met exactly at a point costs that point.
        let r = reach(&curve, 1e-2).unwrap();
        assert!((r.cost - 10.0).abs() < 1e-12);
        // Looser than the cheapest point: that point, as an upper bound.
        assert_eq!(
            reach(&curve, 10.0),
            Some(Reach {
                cost: 1.0,
                upper_bound: true
            })
        );
        // Tighter than every point: not reached.
        assert_eq!(reach(&curve, 1e-5), None);
    }

    #[test]
    fn reach_takes_the_first_crossing_and_skips_failed_points() {
        // A blown-up point (NaN error) first, then a curve that dips below 1e-3 and rises.
        let curve = [(f64::NAN, 0.5), (1e-1, 1.0), (1e-4, 8.0), (1e-2, 64.0)];
        let r = reach(&curve, 1e-3).unwrap();
        // Between (1e-1, 1) and (1e-4, 8): two thirds of the way in log error, 8^(2/3) = 4.
        assert!((r.cost - 4.0).abs() < 1e-12, "{r:?}");
    }

    #[test]
    fn best_and_ratio() {
        let fast = [(1e-2, 1.0), (1e-6, 2.0)];
        let slow = [(1e-2, 10.0), (1e-6, 40.0)];
        let (k, r) = best([&slow[..], &fast[..]], 1e-6).unwrap();
        assert_eq!((k, r.cost), (1, 2.0));
        let ours = reach(&fast, 1e-6);
        let theirs = reach(&slow, 1e-6);
        let ratio = cost_ratio(ours, theirs).unwrap();
        assert_eq!((ratio.cost, ratio.upper_bound), (0.05, false));
        assert_eq!(ratio_text(Some(ratio)), "0.05");
        assert_eq!(cost_ratio(ours, reach(&slow, 1e-9)), None);
        // Ours met the level at its cheapest point: the ratio is a bound.
        let loose = reach(&fast, 1e-1).unwrap();
        assert!(loose.upper_bound);
        let theirs_loose = Some(Reach {
            cost: 4.0,
            upper_bound: false,
        });
        let ratio = cost_ratio(Some(loose), theirs_loose).unwrap();
        assert_eq!((ratio.cost, ratio.upper_bound), (0.25, true));
        assert_eq!(ratio_text(Some(ratio)), "<= 0.25");
        // Theirs is only a bound: unknown.
        assert_eq!(cost_ratio(theirs_loose, Some(loose)), None);
        assert_eq!(ratio_text(None), "-");
    }
}

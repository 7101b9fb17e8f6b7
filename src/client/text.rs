//! What the client verbs print: outcome, state, stats and event lines, values, `info`.

use crate::protocol::{
    Event, EventKind, Info, ParamInfo, ParamKind, State, Stats, Vec3, WireValue,
};
use std::fmt::Write as _;

/// How many positions a state line shows in full; beyond that, the first few and a count.
const POSITIONS_IN_FULL: usize = 4;
/// How many positions a state line shows when there are more than [`POSITIONS_IN_FULL`].
const POSITIONS_SHOWN: usize = 3;

/// A time in seconds, to the microsecond, without trailing zeros: `1.234`.
pub fn seconds(t: f64) -> String {
    let s = format!("{t:.6}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// `applied at tick 1234 (t = 1.234 s)`.
pub fn outcome_line(event: &Event) -> String {
    format!(
        "{} at tick {} (t = {} s)",
        kind_name(event.kind),
        event.tick,
        seconds(event.t)
    )
}

pub fn kind_name(kind: EventKind) -> &'static str {
    match kind {
        EventKind::Applied => "applied",
        EventKind::Rejected => "rejected",
        EventKind::Paused => "paused",
        EventKind::Resumed => "resumed",
        EventKind::Reset => "reset",
        EventKind::Blowup => "blowup",
        EventKind::Released => "released",
        EventKind::Stopped => "stopped",
    }
}

pub fn param_kind_name(kind: ParamKind) -> &'static str {
    match kind {
        ParamKind::Bool => "bool",
        ParamKind::Int => "int",
        ParamKind::Float => "float",
        ParamKind::String => "string",
        ParamKind::Vec3 => "vec3",
    }
}

/// A parameter value as `param set` reads it back: `2000`, `0.001`, `rk4`, `[0, -9.81, 0]`.
pub fn value_text(value: &WireValue) -> String {
    match value {
        WireValue::Bool(b) => b.to_string(),
        WireValue::Int(i) => i.to_string(),
        WireValue::Float(x) => number_text(*x),
        WireValue::Str(s) => s.clone(),
        WireValue::Vec3(v) => format!(
            "[{}, {}, {}]",
            number_text(v[0]),
            number_text(v[1]),
            number_text(v[2])
        ),
    }
}

/// The shortest text that reads back as `x`, with an exponent when `x` is very small or very
/// large: `0.001`, `1e-9`, `2000`.
pub fn number_text(x: f64) -> String {
    let magnitude = x.abs();
    if magnitude != 0.0 && !(1e-4..1e15).contains(&magnitude) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

fn position_text(v: &Vec3) -> String {
    format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2])
}

/// A parameter's valid range, as an interval: `[min, max]`, or `(min, max]` when the value
/// must be above min; `>= min` (`> min`), `<= max`, or `-`.
pub fn range_text(p: &ParamInfo) -> String {
    let (open, above) = if p.min_exclusive {
        ("(", ">")
    } else {
        ("[", ">=")
    };
    match (&p.min, &p.max) {
        (Some(min), Some(max)) => format!("{open}{}, {}]", value_text(min), value_text(max)),
        (Some(min), None) => format!("{above} {}", value_text(min)),
        (None, Some(max)) => format!("<= {}", value_text(max)),
        (None, None) => "-".to_string(),
    }
}

/// What `particled info` prints.
pub fn info_text(info: &Info) -> String {
    let mut out = String::new();
    let keys = &info.keys;
    let lines = [
        ("name", info.name.clone()),
        ("protocol", info.protocol.to_string()),
        ("version", info.version.clone()),
        ("particles", info.particles.to_string()),
        (
            "integrator",
            format!("{} (of {})", info.integrator, info.integrators.join(", ")),
        ),
        ("dt", format!("{} s", info.dt)),
        ("rtf_target", info.rtf_target.to_string()),
    ];
    for (name, value) in lines {
        let _ = writeln!(out, "{name:<11} {value}");
    }
    let key_lines = [
        ("state", &keys.state),
        ("stats", &keys.stats),
        ("events", &keys.events),
        ("force", &keys.force),
        ("param", &keys.param),
        ("control", &keys.control),
        ("snapshot", &keys.snapshot),
    ];
    for (i, (name, key)) in key_lines.iter().enumerate() {
        let label = if i == 0 { "keys" } else { "" };
        let _ = writeln!(out, "{label:<11} {name:<9} {key}");
    }
    let _ = writeln!(out, "parameters");
    let rows: Vec<[String; 5]> = info
        .params
        .iter()
        .map(|p| {
            [
                p.name.clone(),
                param_kind_name(p.kind).to_string(),
                value_text(&p.value),
                range_text(p),
                p.doc.clone(),
            ]
        })
        .collect();
    let header = [
        "name".to_string(),
        "type".to_string(),
        "value".to_string(),
        "range".to_string(),
        "doc".to_string(),
    ];
    let mut widths = [0usize; 4];
    for row in std::iter::once(&header).chain(&rows) {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    for row in std::iter::once(&header).chain(&rows) {
        let _ = writeln!(
            out,
            "  {:<w0$}  {:<w1$}  {:<w2$}  {:<w3$}  {}",
            row[0],
            row[1],
            row[2],
            row[3],
            row[4],
            w0 = widths[0],
            w1 = widths[1],
            w2 = widths[2],
            w3 = widths[3],
        );
    }
    out
}

/// `tick 1234 t 1.234 x [0.000000, 0.001000, 0.000000]`: every position if there are few,
/// else the first few and how many more.
pub fn state_line(state: &State) -> String {
    let mut line = format!("tick {} t {} x", state.tick, seconds(state.t));
    let n = state.x.len();
    let shown = if n <= POSITIONS_IN_FULL {
        n
    } else {
        POSITIONS_SHOWN
    };
    for x in &state.x[..shown] {
        line.push(' ');
        line.push_str(&position_text(x));
    }
    if shown < n {
        let _ = write!(line, " ... ({n} particles)");
    }
    line
}

/// `tick 1234 t 1.234 rtf 1.000 step_us p50 2.1 p99 5.3 late_us p99 40.0 missed 0 energy ...`.
pub fn stats_line(stats: &Stats) -> String {
    let mut line = format!(
        "tick {} t {} rtf {:.3} step_us p50 {:.1} p99 {:.1} late_us p99 {:.1} missed {} energy {:.6e}",
        stats.tick,
        seconds(stats.t),
        stats.rtf,
        stats.step_us.p50,
        stats.step_us.p99,
        stats.late_us.p99,
        stats.missed,
        stats.energy.total,
    );
    if let Some(cg) = &stats.cg {
        let _ = write!(line, " cg {} iters residual {:.2e}", cg.iters, cg.residual);
    }
    if let Some(n) = &stats.newton {
        let _ = write!(
            line,
            " newton {} iters {} backtracks residual {:.2e}{} unconverged {}",
            n.iters,
            n.backtracks,
            n.residual,
            if n.converged { "" } else { " (marked)" },
            n.unconverged
        );
    }
    if stats.paused {
        line.push_str(" paused");
    }
    line
}

/// `tick 1234 applied particled/x/cmd/param {"op":"set",...}`, with the reason (and error
/// code) when there is one.
pub fn event_line(event: &Event) -> String {
    let mut line = format!(
        "tick {} {} {}",
        event.tick,
        kind_name(event.kind),
        event.key.as_deref().unwrap_or("-")
    );
    if let Some(reason) = &event.reason {
        let _ = write!(line, " {reason}");
    }
    if let Some(code) = event
        .detail
        .as_ref()
        .and_then(|d| d.get("code"))
        .and_then(|c| c.as_str())
    {
        let _ = write!(line, " ({code})");
    }
    if let Some(cmd) = &event.cmd {
        let _ = write!(line, " {cmd}");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{self, Energy, Quantiles};

    fn float_param(min: Option<f64>, max: Option<f64>, min_exclusive: bool) -> ParamInfo {
        ParamInfo {
            name: "x".into(),
            kind: ParamKind::Float,
            value: WireValue::Float(0.5),
            min: min.map(WireValue::Float),
            max: max.map(WireValue::Float),
            min_exclusive,
            doc: String::new(),
        }
    }

    #[test]
    fn ranges_show_whether_min_is_allowed() {
        // dt: above 0, up to 1.
        assert_eq!(
            range_text(&float_param(Some(0.0), Some(1.0), true)),
            "(0, 1]"
        );
        assert_eq!(
            range_text(&float_param(Some(0.0), Some(1e9), false)),
            "[0, 1000000000]"
        );
        assert_eq!(range_text(&float_param(Some(0.0), None, true)), "> 0");
        assert_eq!(range_text(&float_param(Some(1e-9), None, false)), ">= 1e-9");
        assert_eq!(range_text(&float_param(None, Some(5.0), false)), "<= 5");
        assert_eq!(range_text(&float_param(None, None, false)), "-");
        let cg = ParamInfo {
            kind: ParamKind::Int,
            min: Some(WireValue::Int(1)),
            max: Some(WireValue::Int(100_000)),
            ..float_param(None, None, false)
        };
        assert_eq!(range_text(&cg), "[1, 100000]");
    }

    #[test]
    fn lines_show_what_matters() {
        let event = Event::new(1234, 1.234, EventKind::Applied);
        assert_eq!(outcome_line(&event), "applied at tick 1234 (t = 1.234 s)");
        assert_eq!(seconds(2.0), "2");
        assert_eq!(seconds(0.0), "0");
        assert_eq!(value_text(&WireValue::Float(1e-9)), "1e-9");
        assert_eq!(value_text(&WireValue::Float(2000.0)), "2000");
        assert_eq!(value_text(&WireValue::Float(0.001)), "0.001");
        assert_eq!(
            value_text(&WireValue::Vec3([0.0, -9.81, 1e-12])),
            "[0, -9.81, 1e-12]"
        );
        for x in [1e-9, 0.1 + 0.2, 1e300, -3.5e-7] {
            assert_eq!(number_text(x).parse::<f64>(), Ok(x), "round trip");
        }

        let few = State {
            tick: 5,
            t: 0.005,
            x: vec![[0.0, 0.5, 0.0]],
            v: None,
        };
        assert_eq!(
            state_line(&few),
            "tick 5 t 0.005 x [0.000000, 0.500000, 0.000000]"
        );
        let many = State {
            x: vec![[0.0; 3]; 10],
            ..few
        };
        let line = state_line(&many);
        assert_eq!(line.matches('[').count(), POSITIONS_SHOWN);
        assert!(line.ends_with("... (10 particles)"), "{line}");

        let stats = Stats {
            tick: 10,
            t: 0.01,
            paused: true,
            integrator: "rk4".into(),
            dt: 0.001,
            rtf_target: 1.0,
            rtf: 0.999,
            step_us: Quantiles {
                p50: 1.0,
                p99: 2.0,
                max: 3.0,
            },
            late_us: Quantiles::default(),
            missed: 0,
            reanchored: 0,
            deriv_evals: 4,
            cg: None,
            newton: None,
            constraints: None,
            energy: Energy::default(),
            particles: 1,
            queue: None,
            states: None,
        };
        let line = stats_line(&stats);
        assert!(line.starts_with("tick 10 t 0.01 rtf 0.999 step_us p50 1.0 p99 2.0"));
        assert!(line.ends_with(" paused"), "{line}");
        let marked = Stats {
            newton: Some(protocol::NewtonStats {
                iters: 20,
                backtracks: 3,
                converged: false,
                residual: 2.5e-4,
                unconverged: 9,
            }),
            paused: false,
            ..stats.clone()
        };
        assert!(
            stats_line(&marked)
                .ends_with(" newton 20 iters 3 backtracks residual 2.50e-4 (marked) unconverged 9"),
            "{}",
            stats_line(&marked)
        );

        let rejected = Event::new(3, 0.003, EventKind::Rejected)
            .with_key("particled/x/cmd/param")
            .with_reason("no such parameter")
            .with_detail("code", "not_found");
        assert_eq!(
            event_line(&rejected),
            "tick 3 rejected particled/x/cmd/param no such parameter (not_found)"
        );
    }
}

//! What the daemon says of itself: its parameters, `info` and `snapshot`.

use super::Stepper;
use crate::protocol::{
    self, ForceCmd, Info, ParamInfo, ParamKind, Snapshot, WireValue, PROTOCOL_VERSION,
};
use crate::sim::force::UserForceKind;
use crate::sim::params::{Kind, Param, Value};
use crate::sim::Method;

impl Stepper {
    /// Every parameter: the simulation's and the loop's `rtf`.
    pub(super) fn params(&self) -> Vec<ParamInfo> {
        let mut params: Vec<ParamInfo> = self.sim.params().iter().map(param_info).collect();
        params.insert(2, param_info(&rtf_param(self.rtf_target)));
        params
    }

    pub(super) fn info(&self) -> Info {
        Info {
            protocol: PROTOCOL_VERSION,
            name: self.opts.name.clone(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            particles: self.sim.system.len() as u32,
            integrators: Method::names().into_iter().map(String::from).collect(),
            integrator: self.sim.method().name().to_string(),
            dt: self.sim.dt(),
            rtf_target: self.rtf_target,
            params: self.params(),
            keys: self.opts.keys.keys(),
            additions: protocol::ADDITIONS.iter().map(|a| a.to_string()).collect(),
            session: self.opts.session.clone(),
        }
    }

    /// Encodes `info` into the cache the `P/info` queryable answers from: after every
    /// change of what it shows (a parameter set, a reset, a halved dt), so that `info` never
    /// waits in the command queue.
    pub(super) fn refresh_info(&self) {
        let bytes = protocol::encode(&self.info());
        *crate::daemon::stepper::sync::lock(&self.shared.info) = bytes;
    }

    pub(super) fn snapshot(&self) -> Snapshot {
        let v3 = |p: &crate::sim::Vec3| [p.x, p.y, p.z];
        Snapshot {
            tick: self.sim.tick(),
            t: self.sim.time(),
            x: self.sim.x().iter().map(v3).collect(),
            v: self.sim.v().iter().map(v3).collect(),
            params: self
                .params()
                .into_iter()
                .map(|p| (p.name, p.value))
                .collect(),
            forces: self
                .sim
                .system
                .user
                .forces()
                .iter()
                .map(|f| match &f.kind {
                    UserForceKind::Constant(c) => ForceCmd::Set {
                        id: f.id.clone(),
                        particles: c.particles.clone(),
                        force: v3(&c.force),
                        client: f.client.clone(),
                    },
                    UserForceKind::Mouse(m) => ForceCmd::Drag {
                        id: f.id.clone(),
                        particle: m.particle,
                        target: v3(&m.target),
                        stiffness: m.stiffness,
                        damping_ratio: m.damping_ratio,
                        client: f.client.clone(),
                        ttl_ms: None,
                    },
                })
                .collect(),
        }
    }
}

/// The loop's own parameter.
pub(super) fn rtf_param(rtf: f64) -> Param {
    Param::float(
        "rtf",
        rtf,
        "real-time factor: simulated seconds per wall second; 0 runs as fast as possible",
    )
    .at_least(0.0)
    .at_most(1e6)
}

pub(super) fn to_wire(v: &Value) -> WireValue {
    match v {
        Value::Bool(b) => WireValue::Bool(*b),
        Value::Int(i) => WireValue::Int(*i),
        Value::Float(x) => WireValue::Float(*x),
        Value::Str(s) => WireValue::Str(s.clone()),
        Value::Vec3(v) => WireValue::Vec3(*v),
    }
}

fn param_info(p: &Param) -> ParamInfo {
    let bound = |b: Option<f64>| {
        b.map(|x| match p.kind {
            Kind::Int => WireValue::Int(x as i64),
            _ => WireValue::Float(x),
        })
    };
    let mut doc = p.doc.clone();
    if let Some(choices) = &p.choices {
        doc = format!("{doc} (one of: {})", choices.join(", "));
    }
    ParamInfo {
        name: p.name.clone(),
        kind: match p.kind {
            Kind::Bool => ParamKind::Bool,
            Kind::Int => ParamKind::Int,
            Kind::Float => ParamKind::Float,
            Kind::Vec3 => ParamKind::Vec3,
            Kind::Str => ParamKind::String,
        },
        value: to_wire(&p.value),
        min: bound(p.min),
        max: bound(p.max),
        min_exclusive: p.min_exclusive,
        doc,
    }
}

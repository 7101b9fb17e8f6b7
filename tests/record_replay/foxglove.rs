//! The Foxglove channels of a recording, read with the `mcap` crate as any tool would: the
//! channels and their schemas, and frames decoded against the states recorded beside them.

use std::collections::HashMap;

use serde_json::Value;

use crate::session::{record_session, session};
use crate::{scene, temp, SCENE, SCENE_NAME};
use particled::daemon::record::{
    RecordedCommand, Recorder, Rgba, StateRecord, StatsMessage, DEFAULT_VIEW_RATE, PARTICLE, PINNED,
};
use particled::daemon::stepper::apply::apply_to_sim;
use particled::protocol::{ForceCmd, ParamCmd, WireValue};
use particled::replay::replay;
use particled::sim::{Energy, StepReport};

/// What the simulation was at a tick, taken while recording.
struct Truth {
    energy: Energy,
    report: StepReport,
    integrator: &'static str,
    dt: f64,
}

/// Within 1e-12, relative: JSON carries the shortest decimal that reads back as the same
/// `f64`, but `serde_json`'s default parser (best effort, not exact) may land an ulp away;
/// [`sphere_positions_as_written`] checks the text itself exactly.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * b.abs().max(1.0)
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

fn v3(v: &Value) -> [f64; 3] {
    [num(&v["x"]), num(&v["y"]), num(&v["z"])]
}

fn assert_v3(v: &Value, want: [f64; 3], what: &str) {
    let got = v3(v);
    assert!(
        got.iter().zip(&want).all(|(a, b)| close(*a, *b)),
        "{what}: {got:?} != {want:?}"
    );
}

fn assert_color(v: &Value, want: Rgba, what: &str) {
    let got = [num(&v["r"]), num(&v["g"]), num(&v["b"]), num(&v["a"])];
    let want = [want.r, want.g, want.b, want.a];
    assert!(
        got.iter().zip(&want).all(|(a, b)| close(*a, *b)),
        "{what}: {got:?} != {want:?}"
    );
}

/// `v` rotated by the unit quaternion `q` (`x, y, z, w` fields).
fn rotate(q: &Value, v: [f64; 3]) -> [f64; 3] {
    let (u, w) = (v3(q), num(&q["w"]));
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let uv = cross(u, v);
    let t = cross(u, [uv[0] + w * v[0], uv[1] + w * v[1], uv[2] + w * v[2]]);
    [v[0] + 2.0 * t[0], v[1] + 2.0 * t[1], v[2] + 2.0 * t[2]]
}

/// Checks `v` against the parts of JSON Schema the schemas use: `type`, `properties` (and no
/// key outside them), `required`, `items`, `oneOf` of constants, `minimum` and `maximum`.
fn validate(schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    if let Some(options) = schema.get("oneOf").and_then(Value::as_array) {
        if !options.iter().any(|o| o.get("const") == Some(v)) {
            return Err(format!("{at}: {v} is none of {options:?}"));
        }
    }
    if let Some(kind) = schema.get("type").and_then(Value::as_str) {
        let ok = match kind {
            "object" => v.is_object(),
            "array" => v.is_array(),
            "number" => v.is_number(),
            "integer" => v.is_u64() || v.is_i64(),
            "string" => v.is_string(),
            "boolean" => v.is_boolean(),
            other => return Err(format!("{at}: the schema has type {other}")),
        };
        if !ok {
            return Err(format!("{at}: {v} is not of type {kind}"));
        }
    }
    if let Some(x) = v.as_f64() {
        if schema
            .get("minimum")
            .and_then(Value::as_f64)
            .is_some_and(|m| x < m)
        {
            return Err(format!("{at}: {x} below the minimum"));
        }
        if schema
            .get("maximum")
            .and_then(Value::as_f64)
            .is_some_and(|m| x > m)
        {
            return Err(format!("{at}: {x} above the maximum"));
        }
    }
    if let Some(object) = v.as_object() {
        let properties = schema.get("properties").and_then(Value::as_object);
        for key in schema
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let key = key
                .as_str()
                .ok_or(format!("{at}: a required key not a string"))?;
            if !object.contains_key(key) {
                return Err(format!("{at}: no '{key}'"));
            }
        }
        for (key, value) in object {
            let sub = properties
                .and_then(|p| p.get(key))
                .ok_or(format!("{at}: '{key}' is not in the schema"))?;
            validate(sub, value, &format!("{at}.{key}"))?;
        }
    }
    if let (Some(items), Some(array)) = (schema.get("items"), v.as_array()) {
        for (i, item) in array.iter().enumerate() {
            validate(items, item, &format!("{at}[{i}]"))?;
        }
    }
    Ok(())
}

/// The schema of each Foxglove topic, checked to be what Foxglove reads: a JSON schema
/// object with its type's name as its title, on a channel with message encoding `json`.
fn foxglove_schemas(bytes: &[u8]) -> HashMap<String, Value> {
    let summary = mcap::Summary::read(bytes)
        .expect("summary reads")
        .expect("a finished file has a summary");
    let channels: HashMap<&str, _> = summary
        .channels
        .values()
        .map(|c| (c.topic.as_str(), c))
        .collect();
    for topic in ["scene", "command", "step_failure", "state", "end"] {
        let c = channels[topic];
        assert_eq!(c.message_encoding, "msgpack", "{topic}");
        assert!(c.schema.is_none(), "{topic}");
    }
    let mut schemas = HashMap::new();
    for (topic, name) in [
        ("/scene", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransform"),
        ("/stats", "particled.Stats"),
    ] {
        let c = channels[topic];
        assert_eq!(c.message_encoding, "json", "{topic}");
        let schema = c.schema.as_ref().expect("a schema");
        assert_eq!(schema.name, name);
        assert_eq!(schema.encoding, "jsonschema");
        let parsed: Value = serde_json::from_slice(&schema.data).expect("the schema is JSON");
        assert_eq!(parsed["type"], "object", "{name}");
        assert_eq!(parsed["title"], name);
        let properties = parsed["properties"].as_object().expect("properties");
        for key in parsed["required"].as_array().expect("required") {
            assert!(
                properties.contains_key(key.as_str().expect("a key")),
                "{key}"
            );
        }
        schemas.insert(topic.to_string(), parsed);
    }
    assert_eq!(channels.len(), 8);
    schemas
}

/// Every message of the file, in order: (topic, log_time, payload).
fn messages(bytes: &[u8]) -> Vec<(String, u64, Vec<u8>)> {
    mcap::MessageStream::new(bytes)
        .expect("stream")
        .map(|m| {
            let m = m.expect("message");
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

/// The particles' sphere positions as the text of a `/scene` message has them, read with the
/// standard library's exact parser.
fn sphere_positions_as_written(text: &str) -> Vec<[f64; 3]> {
    let start = text.find("\"spheres\":[").expect("spheres");
    let end = start
        + text[start..]
            .find("],\"cylinders\"")
            .expect("the end of the spheres");
    text[start..end]
        .split("\"position\":{")
        .skip(1)
        .map(|p| {
            let body = &p[..p.find('}').expect("a closed position")];
            let mut xyz = [f64::NAN; 3];
            for (k, field) in body.split(',').enumerate() {
                let (_, number) = field.split_once(':').expect("a field");
                xyz[k] = number.parse().expect("a number");
            }
            xyz
        })
        .collect()
}

fn entity<'a>(update: &'a Value, id: &str) -> Option<&'a Value> {
    update["entities"]
        .as_array()
        .expect("entities")
        .iter()
        .find(|e| e["id"] == id)
}

/// One `/scene` frame against the state it draws: a sphere per particle at its position,
/// pinned in their own colour, the springs' line list between their particles' positions,
/// the floor as a thin box under the plane y = 0.
fn check_frame(update: &Value, state: &StateRecord, log_time: u64) {
    let particles = entity(update, "particles").expect("a particles entity");
    assert_eq!(particles["frame_id"], "world");
    assert_eq!(particles["timestamp"]["sec"], log_time / 1_000_000_000);
    assert_eq!(particles["timestamp"]["nsec"], log_time % 1_000_000_000);
    assert_eq!(particles["metadata"][0]["value"], state.tick.to_string());
    let spheres = particles["spheres"].as_array().expect("spheres");
    assert_eq!(spheres.len(), state.x.len());
    for (i, (sphere, x)) in spheres.iter().zip(&state.x).enumerate() {
        assert_v3(&sphere["pose"]["position"], *x, &format!("sphere {i}"));
        // A quarter of the springs' rest length, 0.8 / 4, as radius.
        assert_v3(&sphere["size"], [0.1; 3], "sphere size");
        let want = if i == 0 { PINNED } else { PARTICLE };
        assert_color(&sphere["color"], want, &format!("sphere {i}"));
    }
    let links = entity(update, "links").expect("a links entity");
    let lines = links["lines"].as_array().expect("lines");
    assert_eq!(lines.len(), 1, "springs only, no rods");
    assert_eq!(lines[0]["type"], 2, "LINE_LIST");
    let points = lines[0]["points"].as_array().expect("points");
    let indices: Vec<u64> = lines[0]["indices"]
        .as_array()
        .expect("indices")
        .iter()
        .map(|i| i.as_u64().expect("an index"))
        .collect();
    assert_eq!(indices, [0, 1, 1, 2, 2, 3, 3, 4], "the chain's springs");
    // The list's segments run between the springs' particles as the state has them.
    assert_eq!(points.len(), state.x.len());
    for (k, &i) in indices.iter().enumerate() {
        let spring = k / 2;
        let end = state.x[spring + k % 2];
        assert_v3(&points[i as usize], end, &format!("spring {spring}'s end"));
    }
    let colliders = entity(update, "colliders").expect("a colliders entity");
    let cubes = colliders["cubes"].as_array().expect("cubes");
    assert_eq!(cubes.len(), 1);
    let (pose, size) = (&cubes[0]["pose"], v3(&cubes[0]["size"]));
    assert!(
        size[0] >= 2.0 && size[0] == size[1] && size[2] > 0.0,
        "{size:?}"
    );
    // Its top face lies on the floor, its thin axis along the floor's normal.
    assert!(close(v3(&pose["position"])[1] + size[2] / 2.0, 0.0));
    let normal = rotate(&pose["orientation"], [0.0, 0.0, 1.0]);
    assert!(close(normal[0], 0.0) && close(normal[1], 1.0) && close(normal[2], 0.0));
    assert!(
        entity(update, "wires").is_none(),
        "the scene holds nothing to a line"
    );
}

#[test]
fn a_recording_opens_in_foxglove_and_draws_the_recorded_states() {
    let path = temp("foxglove.mcap");
    let mut rec = Recorder::start(&path, SCENE, SCENE_NAME, 1).expect("recorder");
    let mut sim = scene().build();
    let mut truth: HashMap<u64, Truth> = HashMap::new();
    let mut keep = |sim: &particled::sim::Simulation| {
        let truth_now = Truth {
            energy: sim.energy(),
            report: sim.last_report(),
            integrator: sim.method().name(),
            dt: sim.dt(),
        };
        truth.insert(sim.tick(), truth_now);
    };
    rec.state_of(&sim);
    keep(&sim);
    for _ in 0..150 {
        let cmd = match sim.tick() {
            30 => Some(RecordedCommand::Force(ForceCmd::Set {
                id: "push".into(),
                particles: vec![4],
                force: [0.0, 2.0, 0.0],
                client: None,
            })),
            90 => Some(RecordedCommand::Param(ParamCmd::Set {
                values: [(
                    "integrator".to_string(),
                    WireValue::Str("implicit_euler".into()),
                )]
                .into_iter()
                .collect(),
            })),
            _ => None,
        };
        if let Some(cmd) = cmd {
            apply_to_sim(&mut sim, &cmd).expect("applies");
            rec.command(sim.tick(), sim.time(), cmd);
        }
        sim.step().expect("step");
        rec.state_of(&sim);
        keep(&sim);
    }
    rec.final_state_of(&sim);
    rec.finish().expect("finish");

    let bytes = std::fs::read(&path).expect("file");
    let schemas = foxglove_schemas(&bytes);
    let period = 1_000_000_000 / u64::from(DEFAULT_VIEW_RATE);
    let mut state: Option<(u64, StateRecord)> = None;
    let mut state_times = Vec::new();
    let mut frame_times = Vec::new();
    let (mut transforms, mut stats) = (0, 0);
    for (topic, log_time, data) in messages(&bytes) {
        if topic == "state" {
            let record: StateRecord = rmp_serde::from_slice(&data).expect("a state");
            state_times.push(log_time);
            state = Some((log_time, record));
            continue;
        }
        let Some(schema) = schemas.get(&topic) else {
            continue;
        };
        let value: Value = serde_json::from_slice(&data).expect("JSON");
        validate(schema, &value, &topic).unwrap_or_else(|e| panic!("{e}"));
        // Each frame comes right after the state it shows, with its time.
        let (at, record) = state.as_ref().expect("a state before any frame");
        assert_eq!(log_time, *at, "{topic}");
        match topic.as_str() {
            "/scene" => {
                check_frame(&value, record, log_time);
                // Bit for bit in the file.
                let text = std::str::from_utf8(&data).expect("UTF-8");
                let bits = |x: &[[f64; 3]]| -> Vec<u64> {
                    x.iter().flatten().map(|c| c.to_bits()).collect()
                };
                assert_eq!(bits(&sphere_positions_as_written(text)), bits(&record.x));
                frame_times.push(log_time);
            }
            "/tf" => {
                assert_eq!(value["parent_frame_id"], "map");
                assert_eq!(value["child_frame_id"], "world");
                // The scene's +y is the view's +z.
                let up = rotate(&value["rotation"], [0.0, 1.0, 0.0]);
                assert!(close(up[0], 0.0) && close(up[1], 0.0) && close(up[2], 1.0));
                transforms += 1;
            }
            "/stats" => {
                let s: StatsMessage = serde_json::from_value(value).expect("stats");
                let want = &truth[&record.tick];
                assert_eq!((s.tick, s.particles), (record.tick, 5));
                assert!(close(s.t, record.t));
                assert!(close(s.dt, want.dt));
                assert_eq!(s.integrator, want.integrator);
                assert!(close(s.energy.kinetic, want.energy.kinetic));
                assert!(close(s.energy.potential, want.energy.potential));
                assert!(close(s.energy.total, want.energy.total));
                // The kinetic energy of the state itself, every particle 0.1 kg.
                let kinetic: f64 = record
                    .v
                    .iter()
                    .map(|v| 0.05 * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
                    .sum();
                assert!(close(s.energy.kinetic, kinetic), "{s:?}");
                let r = &want.report;
                assert_eq!(
                    [s.step.deriv_evals, s.step.newton_iters, s.step.cg_iters],
                    [r.deriv_evals, r.newton_iters, r.cg_iters]
                );
                assert_eq!(s.step.converged, u8::from(r.converged));
                assert!(close(s.step.cg_residual, r.cg_residual));
                assert_eq!(s.step.contacts, r.contacts);
                assert_eq!(s.rtf.is_some(), stats > 0, "rtf from the second on");
                assert!(s.rtf.is_none_or(|rtf| rtf.is_finite() && rtf > 0.0));
                stats += 1;
            }
            other => panic!("{other}"),
        }
    }
    assert_eq!(state_times.len(), 151);
    assert_eq!((transforms, stats), (frame_times.len(), frame_times.len()));
    // One frame for every 1/30 s of simulated time that holds a state, on the first state
    // in it, and one more on the last state; none in between.
    let bucket = |t: u64| t / period;
    let last = *state_times.last().expect("states");
    let mut due: Vec<u64> = state_times
        .iter()
        .enumerate()
        .filter(|&(i, &t)| i == 0 || bucket(t) > bucket(state_times[i - 1]))
        .map(|(_, &t)| t)
        .collect();
    if due.last() != Some(&last) {
        due.push(last);
    }
    assert_eq!(frame_times, due);
    // 0.3 s of simulated time: a frame in each 1/30 s from the first to the tenth, which
    // starts with the last state.
    assert_eq!(DEFAULT_VIEW_RATE, 30);
    assert_eq!(frame_times.len(), 10, "{frame_times:?}");
    // The solver figures changed with the integrator: RK4 takes four derivEvals a step.
    assert_eq!(truth[&30].report.deriv_evals, 4);
    assert!(truth[&120].report.cg_iters > 0);
}

/// The interactive session (forces, integrator switches, blow-ups, a reset), recorded with
/// every state: it still replays bit for bit, and its view frames stay on a time that never
/// goes back while the ticks in `/stats` start again at the reset.
#[test]
fn an_interactive_session_keeps_its_view_frames_through_a_reset() {
    let path = temp("foxglove-session.mcap");
    record_session(&path, 1, &session());
    let report = replay(&path).expect("replays");
    assert!(report.matched(), "{report}");
    assert!(report.complete, "{report}");
    let bytes = std::fs::read(&path).expect("file");
    let schemas = foxglove_schemas(&bytes);
    let mut ticks = Vec::new();
    let mut times = Vec::new();
    let mut integrators = Vec::new();
    for (topic, log_time, data) in messages(&bytes) {
        if let Some(schema) = schemas.get(&topic) {
            let value: Value = serde_json::from_slice(&data).expect("JSON");
            validate(schema, &value, &topic).unwrap_or_else(|e| panic!("{e}"));
            if topic == "/stats" {
                let s: StatsMessage = serde_json::from_value(value).expect("stats");
                ticks.push(s.tick);
                times.push(log_time);
                if integrators.last() != Some(&s.integrator) {
                    integrators.push(s.integrator);
                }
            }
        }
    }
    assert!(times.windows(2).all(|w| w[0] < w[1]), "{times:?}");
    assert!(ticks.windows(2).any(|w| w[1] < w[0]), "a reset: {ticks:?}");
    assert_eq!(
        integrators,
        ["rk4", "dopri5", "implicit_euler", "symplectic_euler"]
    );
}

//! The per-step path allocates nothing: every integrator, on scenes with springs, fields,
//! user forces and planes, steps with zero heap allocations once built; the second-order
//! implicit integrator on both its starting and its two-step path; and the stepping thread's
//! side of the hand-over to the state publisher (keeping the last good state, handing it
//! over).

use particled::headless::load_scene;
use particled::sim::params::Value;
use particled::sim::Method;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn stepping_allocates_nothing() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes");
    for (scene, dt) in [
        ("cloth", 1e-3),
        ("bouncing", 1e-3),
        ("particle_on_line", 1e-3),
        ("chain", 1e-3),
    ] {
        let scene = load_scene(&dir.join(format!("{scene}.toml"))).unwrap();
        for method in Method::ALL {
            let built = allocations();
            let mut sim = scene.build_with(Some(method), Some(dt));
            assert!(allocations() > built, "the counter sees allocations");
            let last = (sim.system.len() - 1) as u32;
            sim.set_drag("mouse", last, [0.1, 0.2, 0.3], 50.0, 1.0, Some("c"))
                .unwrap();
            sim.set_constant_force("pull", &[0], [0.0, 1.0, 0.0], None)
                .unwrap();
            // Warm up: the first steps may size nothing, but let any lazy state settle.
            for _ in 0..3 {
                sim.step().unwrap();
            }
            let before = allocations();
            for _ in 0..50 {
                sim.step().unwrap();
            }
            let during = allocations() - before;
            assert_eq!(
                during, 0,
                "{} with {method}: {during} allocations in 50 steps",
                scene.name
            );
        }
    }
}

/// The constrained scenes (Witkin's constraint force inside derivEval, its CG, the XPBD
/// projection, the projection onto the constraints after every step) step without
/// allocating under every integrator, XPBD included, also after their constraint
/// parameters change.
#[test]
fn constrained_stepping_allocates_nothing() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes");
    for (scene, dt, param) in [
        ("particle_on_line_constrained", 1.0 / 60.0, "rail.alpha"),
        ("bead_on_wire", 1.0 / 60.0, "wire.radius"),
        ("rod_chain", 1e-3, "chain.alpha"),
    ] {
        let scene = load_scene(&dir.join(format!("{scene}.toml"))).unwrap();
        for method in Method::EVERY {
            let mut sim = scene.build_with(Some(method), Some(dt));
            let mut during = 0;
            for round in 0..2 {
                if round == 1 {
                    let value = if param.ends_with("alpha") { 1e-3 } else { 1.1 };
                    sim.set_params(&[
                        (param.to_string(), Value::Float(value)),
                        ("constraints.ks".to_string(), Value::Float(200.0)),
                    ])
                    .unwrap();
                }
                for _ in 0..3 {
                    sim.step().unwrap();
                }
                let before = allocations();
                for _ in 0..30 {
                    sim.step().unwrap();
                }
                during += allocations() - before;
            }
            assert_eq!(
                during, 0,
                "{} with {method}: {during} allocations in 60 steps",
                scene.name
            );
        }
    }
}

/// The second-order implicit integrator on both of its paths: the backward Euler step that
/// starts it (at the beginning, and again after a reset, which drops its history) and the
/// BDF2 steps that follow (also across a stiffness change, and the comparison with the state
/// it left that every step makes), with Newton iterating (the 60 Hz cloth takes several
/// iterates a step). No step allocates.
#[test]
fn bdf2_allocates_nothing_on_either_path() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes");
    for (scene, dt) in [("chain", 1e-3), ("cloth", 1.0 / 60.0)] {
        let scene = load_scene(&dir.join(format!("{scene}.toml"))).unwrap();
        let mut sim = scene.build_with(Some(Method::Bdf2), Some(dt));
        let mut during = 0;
        let mut newton = 0;
        for round in 0..3 {
            match round {
                1 => {
                    let ks = format!("{}.ks", scene.name);
                    sim.set_params(&[(ks, Value::Float(400.0))]).unwrap()
                }
                2 => sim.reset(),
                _ => {}
            }
            for _ in 0..20 {
                let before = allocations();
                let report = sim
                    .step()
                    .unwrap_or_else(|e| panic!("{} round {round}: {e}", scene.name));
                during += allocations() - before;
                newton = newton.max(report.newton_iters);
            }
        }
        assert!(newton >= 2, "{}: Newton never iterated", scene.name);
        assert_eq!(
            during, 0,
            "{}: {during} allocations in 60 steps",
            scene.name
        );
    }
}

/// The bench's timed loop (`bench::run::drive`, guard included) allocates nothing either,
/// so its wall times measure stepping, not the allocator.
#[test]
fn bench_drive_allocates_nothing() {
    use particled::bench::run::{build, drive, Samples, GUARD_FACTOR};
    use particled::sim::guard::Guard;
    for bs in particled::bench::suite::suite(true) {
        for method in Method::ALL {
            let value = bs.sweep(method)[0];
            let (mut sim, ticks) = build(&bs, method, value);
            let ticks = ticks.min(40);
            let mut out = Samples::zeros(ticks, sim.system.len());
            let mut guard = Guard::new(&sim, GUARD_FACTOR);
            let before = allocations();
            let _ = drive(&mut sim, ticks, 1, &mut out, Some(&mut guard));
            let during = allocations() - before;
            assert_eq!(during, 0, "{} with {method}: {during} allocations", bs.name);
        }
    }
}

/// What the stepping thread does with a state after a step: keep it as the last good one,
/// and hand it over when asked (here every other step; the reader takes it at once).
#[test]
fn keeping_and_handing_over_states_allocates_nothing() {
    use particled::daemon::stepper::{Handover, Inbox, Outbox};
    let scene = load_scene(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/cloth.toml"))
        .unwrap();
    let mut sim = scene.build();
    let n = sim.system.len();
    let (handover, mut outbox, mut inbox) = (Handover::new(n), Outbox::new(n), Inbox::default());
    let before = allocations();
    let mut handed = 0;
    for k in 0..50 {
        sim.step().unwrap();
        assert!(outbox.keep(sim.tick(), sim.time(), sim.x(), sim.v()));
        if k % 2 == 0 && outbox.offer_unasked(&handover) {
            handed += 1;
            let frame = inbox.take(&handover).expect("the frame just handed over");
            assert_eq!(frame.tick, sim.tick());
        }
    }
    let during = allocations() - before;
    assert_eq!(handed, 25);
    assert_eq!(
        during, 0,
        "{during} allocations in 50 steps of {n} particles"
    );
}

//! The per-step path allocates nothing: every integrator, on scenes with springs, fields,
//! user forces and planes, steps with zero heap allocations once built.

use particled::headless::load_scene;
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

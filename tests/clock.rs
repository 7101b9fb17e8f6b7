//! The simulation's clock: the time at a tick is its anchor's time plus the ticks since the
//! anchor times dt (never a running sum), anchored again when dt changes, at a reset and at
//! a restore that does not continue it; a state put back with its clock continues bit for
//! bit.

mod common;

use common::{named, oscillator, simulation};
use particled::sim::force::{Force, Targets, Wind};
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Simulation, Vec3};

/// The damped oscillator in a gusting wind: its forces depend on t, so a time that differs
/// by a bit gives a state that differs.
fn gusty() -> ParticleSystem {
    let mut sys = oscillator(3.0, 0.05, 1.0, 0.0);
    sys.add_force(named(
        "wind",
        Force::Wind(Wind {
            k: 0.5,
            velocity: Vec3::new(0.2, 0.0, 0.0),
            gust: Vec3::new(1.0, 0.5, 0.0),
            frequency: 1.3,
            targets: Targets::All,
        }),
    ));
    sys
}

fn steps(sim: &mut Simulation, n: u64) {
    for _ in 0..n {
        sim.step()
            .unwrap_or_else(|e| panic!("{}: {e}", sim.method()));
    }
}

type Bits = (u64, Vec<[u64; 3]>, Vec<[u64; 3]>);

fn bits(sim: &Simulation) -> Bits {
    let b = |s: &[Vec3]| s.iter().map(|p| p.map(f64::to_bits).into()).collect();
    (sim.time().to_bits(), b(sim.x()), b(sim.v()))
}

fn arrays(s: &[Vec3]) -> Vec<[f64; 3]> {
    s.iter().map(|p| [p.x, p.y, p.z]).collect()
}

/// 10 000 steps of 1e-3 end at t = 10 exactly, with every integrator, and every tick k on the
/// way is at k * 1e-3 to the bit. A running sum of the same steps ends at 9.999999999999897.
/// dopri5 and dop853 write their dense output at the tick's time and carry their trajectory
/// on from there: they take fewer derivative evaluations than ticks (a tick inside a substep
/// already taken costs none), which a trajectory restarted at every tick could not.
#[test]
fn ten_thousand_steps_of_a_millisecond_end_at_ten_seconds_exactly() {
    let summed = (0..10_000).fold(0.0f64, |t, _| t + 1e-3);
    println!("summed: {summed:?}");
    assert_ne!(summed, 10.0);
    for method in Method::EVERY {
        let mut sim = simulation(oscillator(2.0, 0.1, 1.0, 0.5), method, 1e-3);
        for k in 1..=10_000u64 {
            sim.step().unwrap();
            assert_eq!(
                sim.time().to_bits(),
                (k as f64 * 1e-3).to_bits(),
                "{method} tick {k}"
            );
        }
        assert_eq!((sim.tick(), sim.time()), (10_000, 10.0), "{method}");
        if method.is_adaptive() {
            let evals = sim.system.counters.derive;
            println!("{method}: {evals} derivative evaluations in 10 000 ticks");
            assert!(evals < 10_000, "{method}: {evals} derivative evaluations");
        }
    }
}

/// After a change of dt at tick k0 and time t0, the time at tick k is t0 + (k - k0) dt_new
/// to the bit: 10 000 steps of 1e-3 (t = 10), then 2 000 of 5e-4 end at t = 11 exactly, then
/// steps of 1/60 set through `set_params` count from (12 000, 11). Setting dt to the value it
/// has keeps the anchor (the times go on as if nothing had been set).
#[test]
fn after_a_change_of_dt_the_time_is_the_anchor_plus_the_ticks_since_times_the_new_dt() {
    for method in [
        Method::SymplecticEuler,
        Method::Dopri5,
        Method::ImplicitEuler,
    ] {
        let mut sim = simulation(oscillator(2.0, 0.1, 1.0, 0.5), method, 1e-3);
        steps(&mut sim, 10_000);
        assert_eq!(sim.time(), 10.0);
        sim.set_dt(5e-4).unwrap();
        for k in 1..=2_000u64 {
            sim.step().unwrap();
            assert_eq!(
                sim.time().to_bits(),
                (10.0 + k as f64 * 5e-4).to_bits(),
                "{method}"
            );
        }
        assert_eq!((sim.tick(), sim.time()), (12_000, 11.0), "{method}");
        let dt = 1.0 / 60.0;
        sim.set_params(&[("dt".into(), Value::Float(dt))]).unwrap();
        for k in 1..=600u64 {
            sim.step().unwrap();
            if k == 300 {
                sim.set_params(&[("dt".into(), Value::Float(dt))]).unwrap();
                sim.set_dt(dt).unwrap();
            }
            let expected = 11.0 + k as f64 * dt;
            assert_eq!(
                sim.time().to_bits(),
                expected.to_bits(),
                "{method} tick {k}"
            );
        }
        println!("{method}: t = {:?} at tick {}", sim.time(), sim.tick());
    }
}

/// A reset puts the clock back to tick 0 and the scene's start time; dt stays what it was
/// set to, and the ticks after the reset are at k dt exactly.
#[test]
fn a_reset_starts_the_clock_again_at_the_scenes_start() {
    let mut sim = simulation(gusty(), Method::Rk4, 1e-3);
    steps(&mut sim, 1234);
    sim.set_dt(2e-3).unwrap();
    steps(&mut sim, 77);
    sim.reset();
    assert_eq!((sim.tick(), sim.time()), (0, 0.0));
    for k in 1..=5_000u64 {
        sim.step().unwrap();
        assert_eq!(sim.time().to_bits(), (k as f64 * 2e-3).to_bits());
    }
    assert_eq!(sim.time(), 10.0);
    // And the run after the reset is a fresh run at that dt, bit for bit.
    let mut fresh = simulation(gusty(), Method::Rk4, 2e-3);
    steps(&mut fresh, 5_000);
    assert_eq!(bits(&sim), bits(&fresh));
}

/// A roll-back (the state of the tick before, put back with `restore` after a step) keeps the
/// clock's anchor: with rk4, which carries nothing between steps, the run goes on bit for bit
/// as if the step had never been taken, across a change of dt before it. With dopri5 (which
/// restarts its trajectory at a restore) the times stay those of the uninterrupted run.
#[test]
fn a_rolled_back_step_leaves_the_clock_and_the_run_as_they_were() {
    for method in [Method::Rk4, Method::Dopri5] {
        let mut plain = simulation(gusty(), method, 1e-3);
        let mut rolled = simulation(gusty(), method, 1e-3);
        for sim in [&mut plain, &mut rolled] {
            steps(sim, 700);
            sim.set_dt(3e-3).unwrap();
            steps(sim, 111);
        }
        let (tick, t) = (rolled.tick(), rolled.time());
        let (x, v) = (arrays(rolled.x()), arrays(rolled.v()));
        steps(&mut rolled, 1);
        rolled.restore(tick, t, &x, &v);
        assert_eq!(rolled.clock(), plain.clock());
        for k in 0..2_000 {
            plain.step().unwrap();
            rolled.step().unwrap();
            if method == Method::Rk4 {
                assert_eq!(bits(&rolled), bits(&plain), "{method} step {k}");
            } else {
                assert_eq!(rolled.time().to_bits(), plain.time().to_bits(), "step {k}");
            }
        }
    }
}

/// A state saved with its clock (`clock()`, positions, velocities) and put back with
/// `restore_clock` into another simulation of the same scene and dt, whatever that one did
/// before (another number of steps, from another anchor), continues bit for bit as the run
/// it was saved from, after the same restore. Saved at tick 811, after a change of dt at
/// tick 700 (anchor (700, 700 * 1e-3)); the other simulation ran at the new dt from tick 0.
#[test]
fn a_state_restored_with_its_clock_continues_bit_for_bit() {
    for method in [Method::Rk4, Method::Dopri5, Method::SymplecticEuler] {
        let mut saved_from = simulation(gusty(), method, 1e-3);
        steps(&mut saved_from, 700);
        saved_from.set_dt(3e-3).unwrap();
        steps(&mut saved_from, 111);
        let clock = saved_from.clock();
        let t_anchor = 700.0 * 1e-3;
        assert_eq!((clock.anchor_tick, clock.anchor_t), (700, t_anchor));
        let (x, v) = (arrays(saved_from.x()), arrays(saved_from.v()));
        let mut other = simulation(gusty(), method, 3e-3);
        steps(&mut other, 50);
        other.restore_clock(clock, &x, &v);
        saved_from.restore_clock(clock, &x, &v);
        assert_eq!(other.clock(), clock);
        for k in 0..1_000 {
            saved_from.step().unwrap();
            other.step().unwrap();
            assert_eq!(bits(&other), bits(&saved_from), "{method} step {k}");
        }
        // The time is the anchor's, not the restored tick's: 700e-3 + (k - 700) 3e-3.
        let expected = t_anchor + (other.tick() - 700) as f64 * 3e-3;
        assert_eq!(other.time().to_bits(), expected.to_bits(), "{method}");
    }
}

/// A state put back with a time its clock's anchor does not give (another run's, or one
/// made up) is anchored there: the ticks after it are at t + k dt to the bit.
#[test]
fn a_restore_to_a_time_off_the_clock_anchors_it_there() {
    let mut sim = simulation(gusty(), Method::SymplecticEuler, 1e-3);
    steps(&mut sim, 10);
    let t = 0.123_456_789;
    sim.restore(5, t, &[[0.5, 0.0, 0.0]], &[[0.0, 1.0, 0.0]]);
    let clock = sim.clock();
    assert_eq!(
        (clock.tick, clock.t, clock.anchor_tick, clock.anchor_t),
        (5, t, 5, t)
    );
    for k in 1..=1000u64 {
        sim.step().unwrap();
        assert_eq!(sim.time().to_bits(), (t + k as f64 * 1e-3).to_bits());
    }
}

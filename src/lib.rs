//! particled: a particle-dynamics simulation service.
//!
//! Layout (dependencies point one way only):
//!
//! - [`sim`]: the numerical core (particles, forces, collisions, integrators, scenes),
//!   with no I/O and no async.
//! - [`headless`]: scene files in, trajectories out, without the daemon.
//! - [`bench`]: the speed-against-error report (`particled bench`): work-precision sweeps,
//!   references, the peer solver, stability maps, the penalty experiment, plots.
//! - `daemon`: fixed-rate stepping over Zenoh; owns time and the bus, has no numerics.
//! - [`client`]: talking to a running daemon (the CLI's `info`, `watch`, `force`, `param`, `ctl`).

pub mod bench;
pub mod client;
pub mod daemon;
pub mod headless;
pub mod replay;
pub mod sim;

//! particled: a particle-dynamics simulation service.
//!
//! Layout (dependencies point one way only; docs/design.md, "Layers"):
//!
//! - [`sim`]: the numerical core (particles, forces, constraints, collisions, integrators,
//!   scenes), with no I/O and no async.
//! - [`protocol`]: the wire messages, their keys and their MessagePack codec, spoken by the
//!   daemon, the client, the bench and the tests alike.
//! - [`headless`]: scene files in, trajectories out, without the daemon.
//! - [`replay`]: a recording in, its states computed again and compared bit for bit.
//! - [`bench`]: the speed-against-error report (`particled bench`): work-precision sweeps,
//!   references, the peer solver, the hand-written baseline, stability maps, the penalty
//!   experiment, plots.
//! - [`daemon`]: fixed-rate stepping over Zenoh; owns time and the bus, has no numerics.
//! - [`client`]: talking to a running daemon (the CLI's `info`, `watch`, `force`, `param`, `ctl`).

pub mod bench;
pub mod client;
pub mod daemon;
pub mod headless;
pub mod protocol;
pub mod replay;
pub mod sim;

//! Fuzzing the command path: arbitrary bytes and plausible-but-wrong MessagePack maps through
//! the decoder, and every command that decodes through a real stepping thread.
//!
//! The decoder properties run 20 000 cases each; the apply property runs 2 000 cases, each a
//! fresh `Stepper` (particle_on_line or chain) fed a sequence of commands through the same
//! `Request` queue the bus feeds, so the commands take the stepping thread's own apply path.
//! After every command: a refused one left the snapshot (state, parameters, client forces)
//! exactly as it was; an accepted one leaves a simulation that still steps, or reports a
//! blow-up, with a finite state either way. The counts are printed (`--nocapture`).
//!
//! The modules: `mp` (MessagePack values of every type, NaN and infinities included),
//! `commands` (payloads shaped like commands, and valid ones mutated), `decoder` (the decoder
//! properties) and `apply` (the apply path through a real stepping thread).

mod apply;
mod commands;
mod decoder;
mod mp;

use std::sync::atomic::{AtomicU64, Ordering};

fn count(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

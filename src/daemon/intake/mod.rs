//! Commands in: decoding puts and queries in the bus's callbacks (`inlet`), coalescing a
//! drag's stream of targets (`drags`), shedding floods at the door (`rate`), and refusals
//! reported within bounds (`rejections`).

pub mod drags;
pub(crate) mod inlet;
pub mod rate;
pub mod rejections;

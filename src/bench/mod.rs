//! Benchmark runners: stability maps and the penalty experiment.

pub mod penalty;
pub mod stability;

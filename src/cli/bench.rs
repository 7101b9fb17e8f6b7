//! `particled bench`: the work-precision report and the scale section, written into a folder;
//! or (`--encode`) the state encodings' figures, printed.

use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Output folder.
    #[arg(long, default_value = "report")]
    out: PathBuf,
    /// Fewer, coarser points (a smoke run of under a minute).
    #[arg(long)]
    quick: bool,
    /// Timed runs per point after the warm-up (their median is reported).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    repeats: u64,
    /// Only these scenes, comma-separated (oscillator, particle_on_line, chain_1e4,
    /// chain_1e6, cloth, bouncing).
    #[arg(long, value_delimiter = ',')]
    scenes: Option<Vec<String>>,
    /// Only the per-step cost of rk4 and symplectic Euler against the baseline (a hand-written
    /// flat-array step): step_cost.csv and index.md, in seconds.
    #[arg(long, conflicts_with = "scale")]
    step_cost_only: bool,
    /// Only the scale section: ns per particle-step against N (1e2 to 1e5 particles, up to
    /// 1e4 with --quick) and steps per second of the 100 x 100 and 320 x 320 cloths (a full
    /// run includes it).
    #[arg(long, conflicts_with = "scenes")]
    scale: bool,
    /// Only the state encodings: bytes and encode time per message of the plain (`P/state`)
    /// and the packed (`P/state/packed`) state at 1e3, 1e4 and 1e5 particles, printed as a
    /// markdown table (no files written).
    #[arg(long, conflicts_with_all = ["scale", "scenes", "step_cost_only"])]
    encode: bool,
    /// Only the penalty report: penalty.md (the penalty against the constraint, the bead on
    /// its wire, the rod chain against the spring chain) and penalty.svg; index.md is left
    /// as it is (a full run includes it).
    #[arg(long, conflicts_with_all = ["scale", "scenes", "step_cost_only", "encode"])]
    penalty_only: bool,
}

/// Runs the report and prints the files it wrote.
pub fn bench(args: BenchArgs) -> Result<()> {
    if args.encode {
        let repeats = args.repeats as usize;
        let rows = particled::bench::encode::measure(&particled::bench::encode::SIZES, repeats)?;
        print!("{}", particled::bench::encode::markdown(&rows, repeats));
        return Ok(());
    }
    let command_line = std::env::args()
        .enumerate()
        .map(|(i, a)| if i == 0 { "particled".to_string() } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    let opts = particled::bench::Options {
        out: args.out,
        quick: args.quick,
        repeats: args.repeats as usize,
        scenes: args.scenes,
        command_line,
        step_cost_only: args.step_cost_only,
        scale_only: args.scale,
        penalty_only: args.penalty_only,
    };
    let files = particled::bench::run(&opts)?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}

//! The `particled` command line: run the daemon, run scenes headless, talk to a daemon.
//!
//! Parsing and dispatch only; the verbs live in [`cli`]. An error ends the process with one
//! line on stderr, `error: <what>: <why>`, and status 1; its backtrace follows only when the
//! CLI is asked for it (`--backtrace` or `PARTICLED_BACKTRACE=1`), whatever RUST_BACKTRACE says.

mod cli;

use anyhow::Result;
use clap::Parser;
use cli::verbs::{self, Verb};
use cli::{bench, daemon, simulate, Cli, Command};

fn main() {
    let cli = Cli::parse();
    let backtrace = cli::backtrace_wanted(cli.backtrace);
    // anyhow captures a backtrace when RUST_LIB_BACKTRACE (else RUST_BACKTRACE) asks for
    // one; this says it, before any thread starts, so the CLI's own switch decides.
    std::env::set_var("RUST_LIB_BACKTRACE", if backtrace { "1" } else { "0" });
    cli::init_logging(cli.command.default_log_filter());
    if let Err(e) = run(cli.command) {
        eprintln!("{}", cli::error_line(&e));
        if backtrace {
            eprintln!("{}", e.backtrace());
        }
        std::process::exit(1);
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Run(args) => daemon::run(args),
        Command::Replay(args) => daemon::replay(args),
        Command::Simulate(args) => simulate::simulate(args),
        Command::Bench(args) => bench::bench(args),
        Command::Info(args) => verbs::run(args.conn, Verb::Info),
        Command::Watch(args) => verbs::run(
            args.conn,
            Verb::Watch {
                stream: args.stream,
                count: args.count,
                seconds: args.seconds,
                json: args.json,
            },
        ),
        Command::Force(args) => verbs::run(args.conn, Verb::Force(args.op)),
        Command::Param(args) => {
            if let verbs::param::ParamOp::Set { values } = &args.op {
                verbs::param::check_distinct(values);
            }
            verbs::run(args.conn, Verb::Param(args.op))
        }
        Command::Ctl(args) => verbs::run(args.conn, Verb::Ctl(args.op)),
    }
}

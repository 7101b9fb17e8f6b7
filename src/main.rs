//! The `particled` command line: run the daemon, run scenes headless, talk to a daemon.
//!
//! Parsing and dispatch only; the verbs live in [`cli`].

mod cli;

use anyhow::Result;
use clap::Parser;
use cli::verbs::{self, Verb};
use cli::{bench, daemon, simulate, Cli, Command};

fn main() -> Result<()> {
    let cli = Cli::parse();
    cli::init_logging(cli.command.default_log_filter());
    match cli.command {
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

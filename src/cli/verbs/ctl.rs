//! `particled ctl`: run control (pause, resume, reset, step, run until a time).

use super::{emit, ACKNOWLEDGED};
use clap::Subcommand;
use particled::client::{outcome_line, Client, ClientError, ConnectArgs};
use particled::protocol::ControlCmd;

#[derive(clap::Args)]
#[command(after_help = ACKNOWLEDGED)]
pub struct CtlArgs {
    #[command(subcommand)]
    pub op: CtlOp,
    #[command(flatten)]
    pub conn: ConnectArgs,
}

#[derive(Subcommand)]
pub enum CtlOp {
    /// Stop stepping.
    Pause,
    /// Start stepping again.
    Resume,
    /// Back to the scene's t = 0.
    Reset,
    /// Run N steps (only while paused); replies after they ran, with the final tick.
    Step {
        #[arg(default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
        n: u64,
    },
    /// Run, then pause at the first tick with time >= T (seconds); replies when reached.
    RunUntil {
        #[arg(value_name = "T", allow_hyphen_values = true)]
        t: f64,
    },
}

/// Sends the control command and prints when it took effect.
pub async fn ctl(client: &Client, op: CtlOp) -> Result<(), ClientError> {
    let cmd = match op {
        CtlOp::Pause => ControlCmd::Pause {},
        CtlOp::Resume => ControlCmd::Resume {},
        CtlOp::Reset => ControlCmd::Reset {},
        CtlOp::Step { n } => ControlCmd::Step { n },
        CtlOp::RunUntil { t } => ControlCmd::RunUntil { t },
    };
    let event = client.control(&cmd).await?;
    emit(&outcome_line(&event));
    Ok(())
}

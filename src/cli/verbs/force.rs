//! `particled force`: set, drag, impulse and clear user forces, optionally tagged with a
//! client name whose liveliness token holds them.

use super::{emit, ACKNOWLEDGED, CLIENT_TAG};
use crate::cli::shutdown_signal;
use clap::Subcommand;
use particled::client::{outcome_line, parse_vec3, Client, ClientError, ConnectArgs};
use particled::protocol::{ForceCmd, Vec3};

#[derive(clap::Args)]
#[command(after_help = format!("{ACKNOWLEDGED}\n\n{CLIENT_TAG}"))]
pub struct ForceArgs {
    #[command(subcommand)]
    pub op: ForceOp,
    #[command(flatten)]
    pub conn: ConnectArgs,
}

#[derive(Subcommand)]
pub enum ForceOp {
    /// A constant force on each listed particle, every step until cleared or replaced (the
    /// same --id replaces it).
    #[command(after_help = CLIENT_TAG)]
    Set {
        /// The force's id.
        #[arg(long)]
        id: String,
        /// Particle indices (0-based, scene order), comma-separated.
        #[arg(long, value_name = "P,P,...", value_delimiter = ',', required = true)]
        particles: Vec<u32>,
        /// The force on each particle, in newtons.
        #[arg(long, value_name = "FX,FY,FZ", value_parser = parse_vec3, allow_hyphen_values = true)]
        force: Vec3,
        #[command(flatten)]
        tag: ClientTag,
    },
    /// A mouse spring pulling a particle toward a target: f = -m (k (x - target) + 2 zeta
    /// sqrt(k) v); re-sending the same --id moves the target.
    #[command(after_help = CLIENT_TAG)]
    Drag {
        /// The force's id.
        #[arg(long)]
        id: String,
        /// The particle index.
        #[arg(long, value_name = "P")]
        particle: u32,
        /// The point the spring pulls toward.
        #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3, allow_hyphen_values = true)]
        target: Vec3,
        /// Stiffness per unit mass k, in 1/s^2.
        #[arg(long, value_name = "K", allow_hyphen_values = true)]
        stiffness: f64,
        /// Damping ratio zeta (1 is critical).
        #[arg(
            long,
            value_name = "Z",
            default_value_t = 1.0,
            allow_hyphen_values = true
        )]
        damping_ratio: f64,
        /// Release the spring this many milliseconds after this drag unless another drag
        /// of the id renews it (a deadman). None by default.
        #[arg(long, value_name = "MS", allow_negative_numbers = true)]
        ttl_ms: Option<u64>,
        #[command(flatten)]
        tag: ClientTag,
    },
    /// A force on each listed particle for exactly one step.
    Impulse {
        /// Particle indices, comma-separated.
        #[arg(long, value_name = "P,P,...", value_delimiter = ',', required = true)]
        particles: Vec<u32>,
        /// The force on each particle, in newtons.
        #[arg(long, value_name = "FX,FY,FZ", value_parser = parse_vec3, allow_hyphen_values = true)]
        force: Vec3,
    },
    /// Remove one force by --id, or every client force.
    Clear {
        /// The force to remove; every client force when absent.
        #[arg(long)]
        id: Option<String>,
    },
}

#[derive(clap::Args)]
pub struct ClientTag {
    /// Tag the force with client name C. This command holds the liveliness token
    /// P/clients/C, which vanishes when it exits, so the daemon releases the force at once
    /// unless --hold keeps the command running. Untagged by default.
    #[arg(long, value_name = "C")]
    client: Option<String>,
    /// With --client: keep running, and the force on, until Ctrl-C.
    #[arg(long, requires = "client")]
    hold: bool,
}

/// Sends the force command and prints when it took effect; a tagged force holds its
/// client token first, and with --hold until Ctrl-C.
pub async fn force(client: &Client, op: ForceOp) -> Result<(), ClientError> {
    let (cmd, tag) = match op {
        ForceOp::Set {
            id,
            particles,
            force,
            tag,
        } => (
            ForceCmd::Set {
                id,
                particles,
                force,
                client: tag.client.clone(),
            },
            Some(tag),
        ),
        ForceOp::Drag {
            id,
            particle,
            target,
            stiffness,
            damping_ratio,
            ttl_ms,
            tag,
        } => (
            ForceCmd::Drag {
                id,
                particle,
                target,
                stiffness,
                damping_ratio,
                client: tag.client.clone(),
                ttl_ms,
            },
            Some(tag),
        ),
        ForceOp::Impulse { particles, force } => (ForceCmd::Impulse { particles, force }, None),
        ForceOp::Clear { id } => (ForceCmd::Clear { id }, None),
    };
    // The token goes first, so that it exists when the force arrives.
    let token = match tag.as_ref().and_then(|t| t.client.as_deref()) {
        Some(name) => Some(client.declare_client(name).await?),
        None => None,
    };
    let event = client.force(&cmd).await?;
    emit(&outcome_line(&event));
    if let (Some(tag), Some(name)) = (&tag, cmd.client()) {
        if tag.hold {
            eprintln!("holding the force as client '{name}'; Ctrl-C releases it");
            shutdown_signal().await;
        } else {
            eprintln!(
                "note: the force is released now that client '{name}' exits (--hold keeps it)"
            );
        }
    }
    drop(token);
    Ok(())
}

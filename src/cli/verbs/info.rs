//! `particled info`: what a running daemon simulates.

use super::emit;
use particled::client::{Client, ClientError, ConnectArgs};
use particled::protocol;

#[derive(clap::Args)]
pub struct InfoArgs {
    #[command(flatten)]
    pub conn: ConnectArgs,
}

/// Prints the daemon's info, warning when its protocol version differs from this client's.
pub async fn info(client: &Client) -> Result<(), ClientError> {
    let info = client.info().await?;
    if info.protocol != protocol::PROTOCOL_VERSION {
        eprintln!(
            "warning: the daemon speaks protocol {}, this client {}",
            info.protocol,
            protocol::PROTOCOL_VERSION
        );
    }
    emit(particled::client::info_text(&info).trim_end());
    Ok(())
}

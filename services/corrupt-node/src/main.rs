//! `corrupt-node --corruption SPEC [--seed N] [--zenoh-config F]`: see the library docs.

use anyhow::Result;
use clap::Parser;
use corrupt_node::{Cli, Node};

#[tokio::main]
async fn main() -> Result<()> {
    crt_bus::logging::init();
    let cli = Cli::parse();
    let settings = cli.settings()?;
    let session = cli.bus.open().await?;
    let node = Node::declare(&session, settings)
        .await?
        .with_shm(cli.bus.frame_pool()?);
    node.run(crt_bus::shutdown::signal()).await?;
    session
        .close()
        .await
        .map_err(|err| anyhow::anyhow!("closing the Zenoh session: {err}"))
}

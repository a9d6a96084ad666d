//! The command line.

use anyhow::{Context, Result};
use crt_bus::BusArgs;

use crate::control::Active;

/// Corrupt every camera image between robot/cam/raw and robot/cam/corrupted.
#[derive(Debug, clap::Parser)]
#[command(name = "corrupt-node", version)]
pub struct Cli {
    /// Corruption spec, e.g. `gaussian-noise:0.2`, `water-drops`, `none`
    /// (`crt-corrupt --list` prints them all). Changeable at run time on robot/config/corrupt.
    #[arg(long, short = 'c', env = "CRT_CORRUPTION", value_name = "SPEC")]
    pub corruption: String,

    /// Seed every draw derives from, with each frame's episode, step and camera.
    #[arg(long, env = "CRT_CORRUPTION_SEED", default_value_t = 0)]
    pub seed: u64,

    #[command(flatten)]
    pub bus: BusArgs,
}

impl Cli {
    /// The starting config; a bad spec is an error before any session opens.
    pub fn settings(&self) -> Result<Active> {
        let spec = self
            .corruption
            .parse()
            .with_context(|| format!("invalid --corruption {:?}", self.corruption))?;
        Ok(Active {
            spec,
            seed: self.seed,
        })
    }
}

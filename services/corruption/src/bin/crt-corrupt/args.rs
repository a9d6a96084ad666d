//! The command line, and the checked job it turns into.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Parser;
use crt_corruption::Spec;

/// Apply a corruption spec to PNG images: one file; a directory of frames (one episode, in
/// file-name order); or, with --pairs, a clean set into a paired training set.
#[derive(Debug, Parser)]
#[command(name = "crt-corrupt", version)]
pub struct Args {
    /// Corruption spec, e.g. `gaussian-noise:0.2`, `water-drops`, `jpeg@3,motion-blur@2`
    /// (see --list).
    #[arg(long, short = 'c', value_name = "SPEC", required_unless_present_any = ["list", "list_specs"])]
    pub corruption: Option<String>,

    /// Seed every draw derives from (with episode, step and camera).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,

    /// Episode id of the frame(s).
    #[arg(long, default_value_t = 0)]
    pub episode: u64,

    /// Step of the frame; in directory mode, the step of the first frame.
    #[arg(long, default_value_t = 0)]
    pub step: u64,

    /// Camera name, as the frame on the bus would carry it (it salts the draws).
    #[arg(long, default_value = "camera")]
    pub camera: String,

    /// Directory mode: corrupted copies per frame; variant k uses seed + k.
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub variants: u32,

    /// Pairs mode: IN is a clean set (index.jsonl and its images), OUT the paired training set
    /// to create (clean/, corrupted/, pairs.jsonl, meta.json). Each image is corrupted as its
    /// own frame: its episode, step and camera come from the index.
    #[arg(long, conflicts_with_all = ["episode", "step", "camera", "variants"])]
    pub pairs: bool,

    /// Print every corruption with its parameters and defaults.
    #[arg(long)]
    pub list: bool,

    /// Print one spec per line: each corruption at each setting (for gallery scripts).
    #[arg(long)]
    pub list_specs: bool,

    /// Input PNG, a directory of PNG frames, or (--pairs) a clean set folder.
    #[arg(value_name = "IN", required_unless_present_any = ["list", "list_specs"])]
    pub input: Option<PathBuf>,

    /// Output PNG, the directory to write corrupted frames and manifest.jsonl into, or
    /// (--pairs) the folder of the paired set.
    #[arg(value_name = "OUT", required_unless_present_any = ["list", "list_specs"])]
    pub output: Option<PathBuf>,
}

/// A validated request.
#[derive(Debug)]
pub struct Job {
    pub spec: Spec,
    pub seed: u64,
    pub episode: u64,
    pub step: u64,
    pub camera: String,
    pub variants: u32,
    pub input: PathBuf,
    pub output: PathBuf,
}

impl Args {
    pub fn job(&self) -> Result<Job> {
        let (Some(text), Some(input), Some(output)) = (&self.corruption, &self.input, &self.output)
        else {
            bail!("--corruption SPEC, IN and OUT are required (see --help)");
        };
        let spec: Spec = text
            .parse()
            .with_context(|| format!("invalid --corruption {text:?}"))?;
        if self.variants == 0 {
            bail!("--variants must be at least 1");
        }
        Ok(Job {
            spec,
            seed: self.seed,
            episode: self.episode,
            step: self.step,
            camera: self.camera.clone(),
            variants: self.variants,
            input: input.clone(),
            output: output.clone(),
        })
    }
}

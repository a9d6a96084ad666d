//! Directory mode: a sequence of frames in, corrupted copies and a manifest of them out.
//!
//! For looking at a sequence (a frame's step is its file's rank, not its real step). Paired
//! training sets are written by pairs mode only ([`crate::pairs`]).
//!
//! The PNG files of IN_DIR (not its subdirectories), sorted by name, are one episode: frame i is
//! step `--step + i`, so per-episode artifacts (drops, dirt) stay put across the sequence and
//! frame freeze sees its predecessors, exactly as on the bus. Each of the K variants replays
//! the sequence with seed `--seed + k` and its own engine.
//!
//! `OUT_DIR/manifest.jsonl` gets one JSON object per corrupted frame, naming the pair and
//! everything needed to regenerate it:
//! `{"clean":"in/0001.png","corrupted":"0001.v0.png","spec":"water-drops:8","seed":0,
//!   "episode":0,"step":1,"camera":"camera","variant":0}`. `corrupted` is relative to OUT_DIR.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use crt_corruption::{Engine, FrameId};
use serde::Serialize;

use crate::args::Job;
use crate::files;

pub const MANIFEST: &str = "manifest.jsonl";

#[derive(Debug, Serialize)]
struct Pair<'a> {
    clean: String,
    corrupted: String,
    spec: &'a str,
    seed: u64,
    episode: u64,
    step: u64,
    camera: &'a str,
    variant: u32,
}

pub struct Summary {
    pub frames: usize,
    pub written: usize,
    pub manifest: PathBuf,
}

/// The PNG files directly in `dir`, sorted by file name.
fn frames_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut frames = Vec::new();
    for entry in fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = entry?.path();
        let is_png = path
            .extension()
            .is_some_and(|ext| ext.eq_ignore_ascii_case("png"));
        if is_png && path.is_file() {
            frames.push(path);
        }
    }
    frames.sort();
    Ok(frames)
}

pub fn corrupt_directory(job: &Job) -> Result<Summary> {
    let frames = frames_in(&job.input)?;
    if frames.is_empty() {
        bail!("no .png files in {}", job.input.display());
    }
    fs::create_dir_all(&job.output)
        .with_context(|| format!("cannot create {}", job.output.display()))?;
    let manifest_path = job.output.join(MANIFEST);
    let mut manifest = BufWriter::new(
        fs::File::create(&manifest_path)
            .with_context(|| format!("cannot create {}", manifest_path.display()))?,
    );
    let spec = job.spec.to_string();
    let mut written = 0;
    for variant in 0..job.variants {
        let seed = job.seed.wrapping_add(u64::from(variant));
        let mut engine = Engine::new(job.spec.clone(), seed);
        for (index, clean) in frames.iter().enumerate() {
            let id = FrameId {
                episode: job.episode,
                step: job.step + index as u64,
            };
            let mut image = files::load(clean)?;
            files::corrupt(&mut engine, job, id, &mut image)
                .with_context(|| format!("frame {}", clean.display()))?;
            let stem = clean
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let name = format!("{stem}.v{variant}.png");
            files::save(&image, &job.output.join(&name))?;
            let pair = Pair {
                clean: clean.display().to_string(),
                corrupted: name,
                spec: &spec,
                seed,
                episode: id.episode,
                step: id.step,
                camera: &job.camera,
                variant,
            };
            serde_json::to_writer(&mut manifest, &pair)?;
            manifest.write_all(b"\n")?;
            written += 1;
        }
    }
    manifest.flush()?;
    Ok(Summary {
        frames: frames.len(),
        written,
        manifest: manifest_path,
    })
}

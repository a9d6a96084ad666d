//! Pairs mode: the one writer of paired training sets, and the one definition of their format.
//!
//! ```text
//! crt-corrupt --pairs --corruption SPEC [--seed N] CLEAN_SET OUT
//! ```
//!
//! # Input: a clean set (written by `crt-dataset metaworld|libero`)
//!
//! `CLEAN_SET/index.jsonl`, one JSON object per image, with at least these keys (others, such
//! as the simulator's `seed`, are ignored):
//!
//! | key | type | meaning |
//! |---|---|---|
//! | `task` | string | e.g. `"metaworld/reach-v3"` |
//! | `episode` | integer ≥ 0 | unique across the set (not per task) |
//! | `step` | integer ≥ 0 | the control step of the frame |
//! | `camera` | string | the camera name the bus would carry |
//! | `path` | string | the PNG, relative to CLEAN_SET, no `..`, e.g. `metaworld/reach-v3/ep000003/corner2/000012.png` |
//! | `width`, `height` | integers | the PNG's size, checked |
//!
//! `CLEAN_SET/meta.json` is optional; its `"benchmark"` is copied. Blank lines are skipped.
//! Refused, naming the file and line: a missing index, a line that is not such an object, a
//! missing key, a path that is absolute or contains `..` or is not a `.png`, the same path or
//! the same (episode, step, camera) twice, one episode under two tasks, an image whose size
//! differs from its line. An OUT that already holds `pairs.jsonl` is refused too: a paired
//! set is never overwritten.
//!
//! # What is computed
//!
//! One [`Engine`] for the whole set, with SPEC and the seed. Images are processed in bus order:
//! sorted by (task, episode, step), the cameras of one step in index order. Each image is
//! corrupted as frame `FrameId { episode, step }` of its own camera, so its draws are the ones
//! corrupt-node makes for that frame on the bus (the same bytes as single-file mode with
//! `--seed --episode --step --camera`), per-episode artifacts stay put within an episode, and
//! frame freeze holds the previous image of that camera in the set (with a set that keeps
//! every k-th step, the previous *kept* one).
//!
//! # Output: a paired set
//!
//! ```text
//! OUT/clean/<path>        the clean image: a hard link, or a copy where linking fails
//! OUT/clean/index.jsonl   the clean set's own index (and episodes.jsonl, meta.json where it has
//!                         them), linked the same way: what the set knows of each frame (its
//!                         state, the episode's instruction) travels with the pairs
//! OUT/corrupted/<path>    the corrupted image, PNG
//! OUT/pairs.jsonl         one line per pair, in processing (bus) order
//! OUT/meta.json           what made the set
//! ```
//!
//! A `pairs.jsonl` line has exactly these keys, in this order:
//!
//! ```json
//! {"task":"metaworld/reach-v3","episode":3,"step":12,"camera":"corner2",
//!  "clean":"clean/metaworld/reach-v3/ep000003/corner2/000012.png",
//!  "corrupted":"corrupted/metaworld/reach-v3/ep000003/corner2/000012.png",
//!  "spec":"water-drops:8","seed":7}
//! ```
//!
//! `clean` and `corrupted` are relative to OUT; `spec` is the canonical spec (every parameter
//! spelled out), `seed` the run's seed. `meta.json`:
//!
//! ```json
//! {"format":"crt-pairs/1","clean_set":"<CLEAN_SET as given>","benchmark":"metaworld",
//!  "spec":"water-drops:8","seed":7,"pairs":12,"writer":"crt-corrupt 0.1.0"}
//! ```
//!
//! (`benchmark` is `null` when the clean set's meta.json has none.) `pairs.jsonl` is written as
//! `pairs.jsonl.partial` and renamed last, so its presence means the set is complete; an OUT
//! without it is an unfinished run whose files are replaced.

use std::collections::HashSet;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use crt_corruption::{Engine, FrameId};
use serde::Serialize;

use crate::args::Job;
use crate::clean_set::{self, CleanSet};
use crate::files;

pub const FORMAT: &str = "crt-pairs/1";
pub const PAIRS: &str = "pairs.jsonl";
pub const META: &str = "meta.json";
const PARTIAL: &str = "pairs.jsonl.partial";

/// One `pairs.jsonl` line; the field order is the format's key order.
#[derive(Debug, Serialize)]
struct Pair<'a> {
    task: &'a str,
    episode: u64,
    step: u64,
    camera: &'a str,
    clean: String,
    corrupted: String,
    spec: &'a str,
    seed: u64,
}

/// `meta.json`.
#[derive(Debug, Serialize)]
struct Meta<'a> {
    format: &'a str,
    clean_set: String,
    benchmark: Option<&'a str>,
    spec: &'a str,
    seed: u64,
    pairs: usize,
    writer: String,
}

pub struct Summary {
    pub pairs: usize,
    pub episodes: usize,
    pub manifest: PathBuf,
}

/// Corrupts the clean set `job.input` into the paired set `job.output`.
pub fn write_pairs(job: &Job) -> Result<Summary> {
    let out = &job.output;
    let manifest = out.join(PAIRS);
    if manifest.exists() {
        bail!(
            "{} already exists: {} holds a paired set; pick another OUT or remove it first",
            manifest.display(),
            out.display()
        );
    }
    let set = clean_set::read(&job.input)?;
    refuse_set_inside(&set.root, out)?;
    fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;

    let spec = job.spec.to_string();
    let partial = out.join(PARTIAL);
    let mut lines = BufWriter::new(
        fs::File::create(&partial)
            .with_context(|| format!("cannot create {}", partial.display()))?,
    );
    let mut engine = Engine::new(job.spec.clone(), job.seed);
    for image in &set.images {
        let clean = format!("clean/{}", image.path);
        let corrupted = format!("corrupted/{}", image.path);
        write_pair(
            &set,
            image,
            &mut engine,
            &out.join(&clean),
            &out.join(&corrupted),
        )
        .with_context(|| set.at(image))?;
        let pair = Pair {
            task: &image.task,
            episode: image.episode,
            step: image.step,
            camera: &image.camera,
            clean,
            corrupted,
            spec: &spec,
            seed: job.seed,
        };
        serde_json::to_writer(&mut lines, &pair)?;
        lines.write_all(b"\n")?;
    }
    lines
        .flush()
        .with_context(|| format!("cannot write {}", partial.display()))?;
    drop(lines);

    // The clean set's own description travels along, so a paired set stands alone.
    for name in [clean_set::INDEX, "episodes.jsonl", META] {
        let source = set.root.join(name);
        if source.is_file() {
            link_or_copy(&source, &out.join("clean").join(name))?;
        }
    }
    let meta = Meta {
        format: FORMAT,
        clean_set: job.input.display().to_string(),
        benchmark: set.benchmark.as_deref(),
        spec: &spec,
        seed: job.seed,
        pairs: set.images.len(),
        writer: format!("crt-corrupt {}", env!("CARGO_PKG_VERSION")),
    };
    let meta_path = out.join(META);
    let text = serde_json::to_string_pretty(&meta)? + "\n";
    fs::write(&meta_path, text).with_context(|| format!("cannot write {}", meta_path.display()))?;
    // Last: the manifest's presence marks the set complete.
    fs::rename(&partial, &manifest)
        .with_context(|| format!("cannot rename {} to {PAIRS}", partial.display()))?;
    let episodes: HashSet<u64> = set.images.iter().map(|image| image.episode).collect();
    Ok(Summary {
        pairs: set.images.len(),
        episodes: episodes.len(),
        manifest,
    })
}

/// Loads, checks, links and corrupts one image.
fn write_pair(
    set: &CleanSet,
    image: &clean_set::Image,
    engine: &mut Engine,
    clean: &Path,
    corrupted: &Path,
) -> Result<()> {
    let source = set.root.join(&image.path);
    let mut pixels = files::load(&source)?;
    if pixels.dimensions() != (image.width, image.height) {
        bail!(
            "{} is {}x{} but its index line says {}x{}; fix the index or the image",
            source.display(),
            pixels.width(),
            pixels.height(),
            image.width,
            image.height
        );
    }
    link_or_copy(&source, clean)?;
    let id = FrameId {
        episode: image.episode,
        step: image.step,
    };
    let (width, height) = (pixels.width() as usize, pixels.height() as usize);
    engine
        .apply(&image.camera, id, width, height, pixels.as_mut())
        .with_context(|| format!("cannot corrupt {}", source.display()))?;
    create_parent(corrupted)?;
    files::save(&pixels, corrupted)
}

/// `target` becomes a hard link to `source`, or a copy where linking fails (another
/// filesystem, no permission). A file left at `target` by an unfinished run is replaced.
fn link_or_copy(source: &Path, target: &Path) -> Result<()> {
    create_parent(target)?;
    // Removed first, never copied over: a leftover hard link shares the clean image's inode,
    // and copying onto it would truncate the clean image itself.
    match fs::remove_file(target) {
        Ok(()) => {}
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => {}
        Err(err) => {
            return Err(err).with_context(|| format!("cannot replace {}", target.display()))
        }
    }
    if fs::hard_link(source, target).is_ok() {
        return Ok(());
    }
    fs::copy(source, target)
        .map(|_| ())
        .with_context(|| format!("cannot copy {} to {}", source.display(), target.display()))
}

fn create_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(parent) => fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display())),
        None => Ok(()),
    }
}

/// OUT must not hold the clean set: OUT/clean/<path> would then be the clean image itself.
fn refuse_set_inside(root: &Path, out: &Path) -> Result<()> {
    let (Ok(root), Ok(out_dir)) = (root.canonicalize(), out.canonicalize()) else {
        return Ok(()); // OUT does not exist yet, so it holds nothing.
    };
    if root.starts_with(&out_dir) {
        bail!(
            "the clean set {} is inside OUT {}; pick an OUT outside it",
            root.display(),
            out.display()
        );
    }
    Ok(())
}

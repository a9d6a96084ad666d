//! Reading a clean set: `index.jsonl` checked line by line and put in bus order.
//!
//! The input half of the paired-set format ([`crate::pairs`] states all of it). Everything
//! that can be checked without opening an image is checked here, before anything is
//! written: a refusal names the index file and line, and says what to fix.

use std::collections::HashMap;
use std::fs;
use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

pub const INDEX: &str = "index.jsonl";
pub const META: &str = "meta.json";

/// The keys an index line must have; any others are ignored.
const KEYS: &str = "task, episode, step, camera, path, width, height";

/// One image of a clean set, as its index line names it.
#[derive(Debug, Deserialize)]
#[serde(expecting = "a JSON object with task, episode, step, camera, path, width and height")]
pub struct Image {
    pub task: String,
    pub episode: u64,
    pub step: u64,
    pub camera: String,
    /// Relative to the clean set, `/`-separated, a `.png`.
    pub path: String,
    pub width: u32,
    pub height: u32,
    /// The index line it came from, 1-based, for messages.
    #[serde(skip)]
    pub line: usize,
}

/// A checked clean set, its images in bus order.
#[derive(Debug)]
pub struct CleanSet {
    pub root: PathBuf,
    pub index: PathBuf,
    pub images: Vec<Image>,
    /// `meta.json`'s "benchmark", when it has one.
    pub benchmark: Option<String>,
}

impl CleanSet {
    /// `index.jsonl:LINE`, where `image` was listed.
    pub fn at(&self, image: &Image) -> String {
        format!("{}:{}", self.index.display(), image.line)
    }
}

/// Reads and checks the clean set at `root`.
pub fn read(root: &Path) -> Result<CleanSet> {
    let index = root.join(INDEX);
    let text = fs::read_to_string(&index).with_context(|| {
        format!(
            "cannot read {}: a clean set is a folder with {INDEX} (one JSON object per image) \
             and the images it lists, as crt-dataset writes it",
            index.display()
        )
    })?;
    let mut images = Vec::new();
    for (at, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut image: Image = serde_json::from_str(line).map_err(|err| {
            anyhow::anyhow!(
                "{}:{}: {} (column {}); each line must be one JSON object with {KEYS}",
                index.display(),
                at + 1,
                without_position(&err),
                err.column()
            )
        })?;
        image.line = at + 1;
        check_path(&image.path)
            .map_err(|why| anyhow::anyhow!("{}:{}: {why}", index.display(), image.line))?;
        images.push(image);
    }
    if images.is_empty() {
        bail!("{} lists no images", index.display());
    }
    check_unique(&index, &images)?;
    // Bus order: an episode's steps in order, the cameras of a step as the index lists them
    // (the sort is stable).
    images.sort_by(|a, b| (&a.task, a.episode, a.step).cmp(&(&b.task, b.episode, b.step)));
    Ok(CleanSet {
        root: root.to_path_buf(),
        benchmark: benchmark(&root.join(META))?,
        index,
        images,
    })
}

/// serde_json's message without its " at line 1 column N" (the line is always 1 here).
fn without_position(err: &serde_json::Error) -> String {
    let message = err.to_string();
    let suffix = format!(" at line {} column {}", err.line(), err.column());
    message
        .strip_suffix(&suffix)
        .map(str::to_owned)
        .unwrap_or(message)
}

/// A path inside the set: relative, no `..`, a PNG (the corrupted copy is written as one
/// under the same path).
fn check_path(path: &str) -> Result<(), String> {
    let parsed = Path::new(path);
    if path.is_empty() {
        return Err("path is empty".into());
    }
    for component in parsed.components() {
        match component {
            Component::Prefix(_) | Component::RootDir => {
                return Err(format!(
                    "path {path:?} is absolute; paths are relative to the clean set's folder"
                ))
            }
            Component::ParentDir => {
                return Err(format!(
                    "path {path:?} leaves the clean set (..); paths must stay inside its folder"
                ))
            }
            Component::CurDir | Component::Normal(_) => {}
        }
    }
    let is_png = parsed
        .extension()
        .is_some_and(|ext| ext.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(format!(
            "path {path:?} is not a .png; a clean set holds PNG images"
        ));
    }
    Ok(())
}

/// No two lines may name one file, one frame of one camera, or one episode under two tasks:
/// the engine draws by (episode, step, camera), so any of these would give two images the
/// same draws (or write one file twice).
fn check_unique(index: &Path, images: &[Image]) -> Result<()> {
    let mut paths: HashMap<&str, usize> = HashMap::new();
    let mut frames: HashMap<(u64, u64, &str), usize> = HashMap::new();
    let mut tasks: HashMap<u64, (&str, usize)> = HashMap::new();
    let at = |line: usize| format!("{}:{line}", index.display());
    for image in images {
        if let Some(first) = paths.insert(&image.path, image.line) {
            bail!(
                "{}: path {:?} is already listed on line {first}",
                at(image.line),
                image.path
            );
        }
        let frame = (image.episode, image.step, image.camera.as_str());
        if let Some(first) = frames.insert(frame, image.line) {
            bail!(
                "{}: episode {} step {} camera {:?} is already listed on line {first}; each \
                 frame of a camera must appear once",
                at(image.line),
                image.episode,
                image.step,
                image.camera
            );
        }
        let (task, first) = *tasks
            .entry(image.episode)
            .or_insert((&image.task, image.line));
        if task != image.task {
            bail!(
                "{}: episode {} is under task {:?} here but under {task:?} on line {first}; \
                 episode ids must be unique across the set (the corruption draws depend on \
                 the episode, not the task)",
                at(image.line),
                image.episode,
                image.task
            );
        }
    }
    Ok(())
}

/// `meta.json`'s "benchmark" string; no `meta.json` means none.
fn benchmark(meta: &Path) -> Result<Option<String>> {
    let text = match fs::read_to_string(meta) {
        Ok(text) => text,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(err) => return Err(err).with_context(|| format!("cannot read {}", meta.display())),
    };
    let value: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not valid JSON", meta.display()))?;
    Ok(value
        .get("benchmark")
        .and_then(|b| b.as_str())
        .map(str::to_owned))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_must_stay_inside_the_set() {
        assert!(check_path("metaworld/reach-v3/ep000003/corner2/000012.png").is_ok());
        assert!(check_path("./a.PNG").is_ok());
        for bad in [
            "",
            "/etc/a.png",
            "../a.png",
            "a/../../b.png",
            "a/b.jpg",
            "a",
        ] {
            assert!(check_path(bad).is_err(), "{bad:?}");
        }
    }
}

//! Reading and writing RGB8 images, and the single-file mode.

use std::path::Path;

use anyhow::{Context, Result};
use crt_corruption::{Engine, FrameId};
use image::RgbImage;

use crate::args::Job;

/// Loads any PNG (grey, RGBA, 16-bit) as RGB8; alpha is dropped, as a camera has none.
pub fn load(path: &Path) -> Result<RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("cannot read image {}", path.display()))?
        .into_rgb8())
}

pub fn save(image: &RgbImage, path: &Path) -> Result<()> {
    image
        .save(path)
        .with_context(|| format!("cannot write image {}", path.display()))
}

/// Corrupts `image` in place as frame `id` of `job`'s camera.
pub fn corrupt(engine: &mut Engine, job: &Job, id: FrameId, image: &mut RgbImage) -> Result<()> {
    let (width, height) = (image.width() as usize, image.height() as usize);
    engine
        .apply(&job.camera, id, width, height, image.as_mut())
        .context("cannot corrupt image")
}

pub fn corrupt_file(job: &Job) -> Result<()> {
    let mut image = load(&job.input)?;
    let mut engine = Engine::new(job.spec.clone(), job.seed);
    let id = FrameId {
        episode: job.episode,
        step: job.step,
    };
    corrupt(&mut engine, job, id, &mut image)?;
    save(&image, &job.output)
}

//! Restores the images of a frame, in as few inference calls as possible, through a gate.
//!
//! Gates: `always` restores every image (the paper's behaviour); `detect` runs the detector first
//! and passes images it scores below the threshold through untouched, bit for bit; `blend` keeps
//! the model's output only where its own mask says the image is corrupted
//! (`mask · restored + (1 − mask) · input`).
//!
//! Images that run at the same size (all of them, for a fixed-size model) go through a model as
//! one batch; the buffers live here and are reused from frame to frame. An image is overwritten
//! only after its batch ran, so a failed inference leaves it as it came, marked `FAILED`. A failed
//! detector restores (the safe side): the record then has no score for those images.

use crt_bus::wire::pb::{ImageRestoration, RestorationRecord, RestorationStatus};
use crt_bus::wire::{Frame, Image};

use crate::detector::{Detection, Detector};
use crate::model::{InputSize, RestorationModel};
use crate::pixels::{chw_to_rgb8, resize_rgb8, rgb8_to_chw};

/// When to restore.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gate {
    Always,
    Detect { threshold: f32 },
    Blend,
}

impl Gate {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Always => "always",
            Self::Detect { .. } => "detect",
            Self::Blend => "blend",
        }
    }
}

/// What restoring one frame did.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub record: RestorationRecord,
    /// Images whose inference failed (left as they came).
    pub failed_images: usize,
    /// Images the gate passed through untouched.
    pub passed_images: usize,
}

/// Buffers for building a batch at one size, reused from frame to frame.
#[derive(Default)]
struct Batch {
    input: Vec<f32>,
    /// One image's restored floats blended with its input (the `blend` gate).
    blended: Vec<f32>,
    resized: Vec<u8>,
    restored: Vec<u8>,
}

impl Batch {
    /// Fills `input` with `images[group]`, each resized to (h, w) where it is not that size.
    fn fill(&mut self, images: &[Image], group: &[usize], (h, w): (usize, usize)) {
        self.input.clear();
        for &index in group {
            let image = &images[index];
            let (ih, iw) = (image.height as usize, image.width as usize);
            if (ih, iw) == (h, w) {
                rgb8_to_chw(&image.data, &mut self.input);
            } else {
                resize_rgb8(&image.data, iw, ih, &mut self.resized, w, h);
                rgb8_to_chw(&self.resized, &mut self.input);
            }
        }
    }
}

pub struct Restorer {
    model: RestorationModel,
    detector: Option<Detector>,
    gate: Gate,
    batch: Batch,
}

impl Restorer {
    /// A restorer; `detect` needs a detector and `blend` a model with a mask output.
    pub fn new(
        model: RestorationModel,
        detector: Option<Detector>,
        gate: Gate,
    ) -> anyhow::Result<Self> {
        match gate {
            Gate::Detect { threshold } if !(0.0..=1.0).contains(&threshold) => {
                anyhow::bail!("--threshold {threshold} is outside [0, 1]")
            }
            Gate::Detect { .. } if detector.is_none() => {
                anyhow::bail!("--gate detect needs --detector FILE.onnx")
            }
            Gate::Blend if !model.has_mask() => {
                anyhow::bail!(
                    "--gate blend needs a model with a \"mask\" output; {} has none",
                    model.id
                )
            }
            _ => {}
        }
        Ok(Self {
            model,
            detector,
            gate,
            batch: Batch::default(),
        })
    }

    pub fn model(&self) -> &RestorationModel {
        &self.model
    }

    pub fn detector(&self) -> Option<&Detector> {
        self.detector.as_ref()
    }

    /// Restores `frame`'s images in place and records what happened in `frame.restoration`.
    pub fn restore(&mut self, frame: &mut Frame) -> Outcome {
        let count = frame.images.len();
        let detections = self.detect(frame);
        let mut statuses = vec![RestorationStatus::Failed; count];
        let mut to_restore = Vec::with_capacity(count);
        for index in 0..count {
            let pass = match (self.gate, &detections[index]) {
                (Gate::Detect { threshold }, Some(detection)) => detection.score < threshold,
                _ => false,
            };
            if pass {
                statuses[index] = RestorationStatus::PassedThrough;
            } else {
                to_restore.push(index);
            }
        }

        let input_size = self.model.input_size.clone();
        for (size, group) in groups(&frame.images, &to_restore, &input_size) {
            match self.run_group(&mut frame.images, &group, size) {
                Ok(()) => group
                    .iter()
                    .for_each(|&i| statuses[i] = RestorationStatus::Restored),
                Err(err) => tracing::warn!(
                    episode = frame.episode,
                    step = frame.step,
                    images = group.len(),
                    "inference failed, passing the images on unrestored: {err:#}"
                ),
            }
        }

        let images = frame
            .images
            .iter()
            .zip(&statuses)
            .zip(&detections)
            .map(|((image, status), detection)| ImageRestoration {
                camera: image.camera.clone(),
                status: *status as i32,
                detector_score: detection.as_ref().map(|d| d.score),
                detected_corruption: detection.as_ref().and_then(|d| d.kind.clone()),
            })
            .collect();
        let record = RestorationRecord {
            model_id: self.model.id.clone(),
            model_sha256: self.model.sha256.clone(),
            mode: self.gate.name().into(),
            images,
        };
        frame.restoration = Some(record.clone());
        let count_of = |wanted| statuses.iter().filter(|s| **s == wanted).count();
        Outcome {
            record,
            failed_images: count_of(RestorationStatus::Failed),
            passed_images: count_of(RestorationStatus::PassedThrough),
        }
    }

    /// The detector's verdict per image (None where the gate has no detector or it failed).
    fn detect(&mut self, frame: &Frame) -> Vec<Option<Detection>> {
        let mut detections = vec![None; frame.images.len()];
        let Some(detector) = self
            .detector
            .as_mut()
            .filter(|_| matches!(self.gate, Gate::Detect { .. }))
        else {
            return detections;
        };
        let all: Vec<usize> = (0..frame.images.len()).collect();
        for ((h, w), group) in groups(&frame.images, &all, &detector.input_size) {
            self.batch.fill(&frame.images, &group, (h, w));
            match detector.run(&self.batch.input, (group.len(), h, w)) {
                Ok(verdicts) => {
                    for (index, verdict) in group.iter().zip(verdicts) {
                        detections[*index] = Some(verdict);
                    }
                }
                Err(err) => tracing::warn!(
                    episode = frame.episode,
                    step = frame.step,
                    "detector failed, restoring these images: {err:#}"
                ),
            }
        }
        detections
    }

    fn run_group(
        &mut self,
        images: &mut [Image],
        group: &[usize],
        (h, w): (usize, usize),
    ) -> anyhow::Result<()> {
        self.batch.fill(images, group, (h, w));
        let blend = self.gate == Gate::Blend;
        let Batch {
            input,
            blended,
            resized,
            restored,
        } = &mut self.batch;
        self.model
            .run_with(input, (group.len(), h, w), |outputs, mask| {
                let (plane, pixels) = (3 * h * w, h * w);
                for (slot, &index) in group.iter().enumerate() {
                    let mut output = &outputs[slot * plane..(slot + 1) * plane];
                    if let Some(mask) = mask.filter(|_| blend) {
                        blended.clear();
                        blended.extend_from_slice(output);
                        blend_in_place(
                            blended,
                            &input[slot * plane..(slot + 1) * plane],
                            &mask[slot * pixels..(slot + 1) * pixels],
                            pixels,
                        );
                        output = blended;
                    }
                    write_back(&mut images[index], output, (h, w), restored, resized);
                }
            })
    }
}

/// Replaces `image`'s pixels with the restored CHW `output` (at the run size `(h, w)`, resized
/// back to the image's own size where that differs).
fn write_back(
    image: &mut Image,
    output: &[f32],
    (h, w): (usize, usize),
    restored: &mut Vec<u8>,
    resized: &mut Vec<u8>,
) {
    let (ih, iw) = (image.height as usize, image.width as usize);
    // A new buffer for the restored pixels: the received ones may be a read-only view into the
    // sender's shared memory.
    let mut pixels = vec![0u8; 3 * ih * iw];
    if (ih, iw) == (h, w) {
        chw_to_rgb8(output, &mut pixels);
    } else {
        restored.resize(3 * h * w, 0);
        chw_to_rgb8(output, restored);
        resize_rgb8(restored, w, h, resized, iw, ih);
        pixels.copy_from_slice(resized);
    }
    image.data = pixels.into();
}

/// `restored ← mask · restored + (1 − mask) · input`, per image, the mask shared by the channels.
fn blend_in_place(restored: &mut [f32], input: &[f32], mask: &[f32], pixels: usize) {
    for ((out_image, in_image), mask_image) in restored
        .chunks_mut(3 * pixels)
        .zip(input.chunks(3 * pixels))
        .zip(mask.chunks(pixels))
    {
        for (out_plane, in_plane) in out_image.chunks_mut(pixels).zip(in_image.chunks(pixels)) {
            for ((out, &original), &m) in out_plane.iter_mut().zip(in_plane).zip(mask_image) {
                let m = if m.is_nan() { 1.0 } else { m.clamp(0.0, 1.0) };
                *out = m * *out + (1.0 - m) * original;
            }
        }
    }
}

/// `indices` grouped by the size each image runs at, in order of first appearance.
fn groups(
    images: &[Image],
    indices: &[usize],
    size: &InputSize,
) -> Vec<((usize, usize), Vec<usize>)> {
    let mut groups: Vec<((usize, usize), Vec<usize>)> = Vec::new();
    for &index in indices {
        let image = &images[index];
        let run = size.run_size(image.height as usize, image.width as usize);
        match groups.iter_mut().find(|(s, _)| *s == run) {
            Some((_, members)) => members.push(index),
            None => groups.push((run, vec![index])),
        }
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::blend_in_place;

    #[test]
    fn blending_keeps_the_input_where_the_mask_is_zero() {
        // One 2-pixel image: mask 0 on the first pixel, 1 on the second.
        let input = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        let mut restored = [0.9; 6];
        blend_in_place(&mut restored, &input, &[0.0, 1.0], 2);
        assert_eq!(restored, [0.1, 0.9, 0.3, 0.9, 0.5, 0.9]);
    }

    #[test]
    fn half_a_mask_averages() {
        let mut restored = [1.0; 3];
        blend_in_place(&mut restored, &[0.0; 3], &[0.5], 1);
        assert_eq!(restored, [0.5; 3]);
    }
}

//! Restores every image of a frame in as few inference calls as possible.
//!
//! Images that run at the same size (all of them, for a fixed-size model) go through the model
//! as one batch. The buffers live here and are reused from frame to frame. An image is only
//! overwritten after its batch ran, so a failed inference leaves the input untouched, marked
//! `FAILED` in the record: the consumer decides what to do with an unrestored frame.

use crt_bus::wire::pb::{ImageRestoration, RestorationRecord, RestorationStatus};
use crt_bus::wire::{Frame, Image};

use crate::model::RestorationModel;
use crate::pixels::{chw_to_rgb8, resize_rgb8, rgb8_to_chw};

/// What restoring one frame did.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub record: RestorationRecord,
    /// Images whose inference failed (left as they came).
    pub failed_images: usize,
}

pub struct Restorer {
    model: RestorationModel,
    mode: String,
    batch_in: Vec<f32>,
    batch_out: Vec<f32>,
    resized: Vec<u8>,
    restored: Vec<u8>,
}

impl Restorer {
    pub fn new(model: RestorationModel) -> Self {
        Self {
            model,
            mode: "always".into(),
            batch_in: Vec::new(),
            batch_out: Vec::new(),
            resized: Vec::new(),
            restored: Vec::new(),
        }
    }

    pub fn model(&self) -> &RestorationModel {
        &self.model
    }

    /// Restores `frame`'s images in place and records what happened in `frame.restoration`.
    pub fn restore(&mut self, frame: &mut Frame) -> Outcome {
        let run_sizes: Vec<(usize, usize)> = frame
            .images
            .iter()
            .map(|image| {
                self.model
                    .input_size
                    .run_size(image.height as usize, image.width as usize)
            })
            .collect();
        let mut statuses = vec![RestorationStatus::Failed; frame.images.len()];

        let mut pending: Vec<usize> = (0..frame.images.len()).collect();
        while let Some(&first) = pending.first() {
            let size = run_sizes[first];
            let (group, rest): (Vec<usize>, Vec<usize>) =
                pending.iter().partition(|&&index| run_sizes[index] == size);
            pending = rest;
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
            .map(|(image, status)| ImageRestoration {
                camera: image.camera.clone(),
                status: *status as i32,
                detector_score: None,
            })
            .collect();
        let record = RestorationRecord {
            model_id: self.model.id.clone(),
            model_sha256: self.model.sha256.clone(),
            mode: self.mode.clone(),
            images,
        };
        frame.restoration = Some(record.clone());
        Outcome {
            record,
            failed_images: statuses
                .iter()
                .filter(|s| **s == RestorationStatus::Failed)
                .count(),
        }
    }

    fn run_group(
        &mut self,
        images: &mut [Image],
        group: &[usize],
        (run_h, run_w): (usize, usize),
    ) -> anyhow::Result<()> {
        self.batch_in.clear();
        for &index in group {
            let image = &images[index];
            let (h, w) = (image.height as usize, image.width as usize);
            if (h, w) == (run_h, run_w) {
                rgb8_to_chw(&image.data, &mut self.batch_in);
            } else {
                resize_rgb8(&image.data, w, h, &mut self.resized, run_w, run_h);
                rgb8_to_chw(&self.resized, &mut self.batch_in);
            }
        }
        self.model.run(
            &self.batch_in,
            group.len(),
            run_h,
            run_w,
            &mut self.batch_out,
        )?;

        let plane = 3 * run_h * run_w;
        for (slot, &index) in group.iter().enumerate() {
            let output = &self.batch_out[slot * plane..(slot + 1) * plane];
            let image = &mut images[index];
            let (h, w) = (image.height as usize, image.width as usize);
            if (h, w) == (run_h, run_w) {
                chw_to_rgb8(output, &mut image.data);
            } else {
                self.restored.resize(plane, 0);
                chw_to_rgb8(output, &mut self.restored);
                resize_rgb8(&self.restored, run_w, run_h, &mut self.resized, w, h);
                image.data.copy_from_slice(&self.resized);
            }
        }
        Ok(())
    }
}

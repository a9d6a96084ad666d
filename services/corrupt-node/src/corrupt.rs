//! What corrupt-node does to one frame: every image through the engine, then the record.

use crt_bus::wire::pb::CorruptionRecord;
use crt_bus::wire::Frame;
use crt_corruption::{Engine, EngineError, FrameId};

/// Corrupts every image of `frame` in place and records the spec and seed.
///
/// Only images are touched (and `corruption` set); everything else passes as it came. On error
/// the frame is partly corrupted and must be dropped, not published.
pub fn corrupt_frame(engine: &mut Engine, frame: &mut Frame) -> Result<(), EngineError> {
    let id = FrameId {
        episode: frame.episode,
        step: frame.step,
    };
    for image in &mut frame.images {
        // Received pixels may be a view into the sender's shared memory, which is read-only:
        // the corrupted image is written into this node's own buffer (a received frame's one
        // copy here), then published from it.
        let mut pixels = Vec::from(std::mem::take(&mut image.data));
        engine.apply(
            &image.camera,
            id,
            image.width as usize,
            image.height as usize,
            &mut pixels,
        )?;
        image.data = pixels.into();
    }
    frame.corruption = Some(CorruptionRecord {
        spec: engine.spec().to_string(),
        seed: engine.seed(),
    });
    Ok(())
}

//! Frame freeze: the camera or its link stalls and the previous frame is delivered again.
//!
//! This is the one corruption with memory. Each step, with the severity's probability, the
//! image is replaced by the frame this item last let through on the same camera; otherwise
//! the image passes and becomes the new held frame. A freeze therefore lasts a random number of
//! steps (geometric), as stalls do. The first frame of an episode (and any frame after a size
//! change) always passes: a frame from another episode or camera mode is never replayed.
//!
//! The draw is per step, so a replay of the same frame sequence freezes at the same steps;
//! the output also depends on which frames came before, which is the point.
//! Place it last in a spec to freeze the final output; anything after it is applied afresh to
//! the frozen frame.

use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::{DrawKey, Draws, Stream};

/// Whether the link stalls is decided anew at every step.
pub const DRAWS: Draws = Draws::PerStep;

/// Probability that a step repeats the held frame, per severity.
pub const SEVERITY: [f64; 5] = [0.05, 0.1, 0.2, 0.35, 0.5];

/// The frame a freeze would repeat, for one camera and one spec item.
#[derive(Debug, Default, Clone)]
pub struct HeldFrame {
    episode: u64,
    width: usize,
    height: usize,
    bytes: Vec<u8>,
}

impl HeldFrame {
    fn matches(&self, key: &DrawKey, image: &Rgb8<'_>) -> bool {
        !self.bytes.is_empty()
            && self.episode == key.episode
            && (self.width, self.height) == (image.width(), image.height())
    }
}

/// Returns whether the frame was frozen.
pub fn apply(
    image: &mut Rgb8<'_>,
    severity: Severity,
    key: &DrawKey,
    mut stream: Stream,
    held: &mut HeldFrame,
) -> bool {
    let frozen = held.matches(key, image) && stream.unit() < severity.pick(&SEVERITY);
    if frozen {
        image.data_mut().copy_from_slice(&held.bytes);
    } else {
        held.episode = key.episode;
        held.width = image.width();
        held.height = image.height();
        held.bytes.clear();
        held.bytes.extend_from_slice(image.data());
    }
    frozen
}

pub fn describe() -> String {
    format!(
        "repeats the previous frame of this camera (stateful; never across episodes); \
         probability per step {}",
        table(&SEVERITY)
    )
}

//! Dead and stuck pixels: sensor defects that never change.
//!
//! A share of the pixels, placed once per episode and camera, is forced to a fixed value: half
//! of them dead (black), the rest stuck — hot (white) or one channel saturated (red, green or
//! blue), as defective photosites of a Bayer sensor show up after demosaicing.

use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// A defective photosite stays where it is on the sensor.
pub const DRAWS: Draws = Draws::PerEpisode;

/// Share of pixels affected, per severity.
pub const SEVERITY: [f64; 5] = [0.0005, 0.001, 0.002, 0.005, 0.01];

/// The values a defective pixel can be stuck at; dead (black) has half the weight.
const STUCK: [[u8; 3]; 4] = [[255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255]];

/// How many pixels of a `width`×`height` image are defective at this severity (at least one).
pub fn count(width: usize, height: usize, severity: Severity) -> usize {
    ((severity.pick(&SEVERITY) * (width * height) as f64).round() as usize).max(1)
}

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream) {
    let (width, height) = (image.width(), image.height());
    for _ in 0..count(width, height, severity) {
        let (x, y) = (stream.below(width), stream.below(height));
        let kind = stream.below(2 * STUCK.len());
        let rgb = STUCK.get(kind).copied().unwrap_or([0, 0, 0]);
        image.set_pixel(x, y, rgb);
    }
}

pub fn describe() -> String {
    format!(
        "pixels fixed for the episode, half dead (black), half stuck (white, red, green or \
         blue); share of pixels {}",
        table(&SEVERITY)
    )
}

//! Water drops: lens contamination from splashes, condensation or humidity.
//!
//! Several semi-transparent circular drops with Gaussian blur at random locations (the paper's
//! description), drawn once per episode and camera: a drop on the lens stays put while the
//! robot moves. Each drop shows the scene behind it blurred and slightly brightened, as water
//! on a lens does. Every size and weight below is a documented default, not the paper's (it
//! gives none).

use crate::corruptions::blob::{self, Blob};
use crate::corruptions::Scratch;
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// A drop on the lens stays put while the robot moves.
pub const DRAWS: Draws = Draws::PerEpisode;

/// Drops per image by default.
pub const DEFAULT_COUNT: u32 = 8;
/// Fewest and most drops a spec may ask for.
pub const MIN_COUNT: u32 = 1;
pub const MAX_COUNT: u32 = 64;
/// A drop's radius is uniform in this range, as a fraction of min(H, W).
pub const RADIUS: (f64, f64) = (0.04, 0.10);
/// A drop's peak opacity is uniform in this range.
pub const OPACITY: (f64, f64) = (0.5, 0.8);
/// Blur seen through a drop: sigma = this × the drop's radius.
pub const BLUR_SIGMA_PER_RADIUS: f64 = 0.35;
/// The whitish sheen mixed into what a drop shows.
pub const TINT: [f64; 3] = [235.0, 240.0, 245.0];
pub const TINT_MIX: f64 = 0.15;
/// The outer share of the radius over which a drop's edge fades.
pub const FEATHER: f64 = 0.3;

/// The drops of one episode on one camera.
pub fn drops(width: usize, height: usize, count: u32, stream: &mut Stream) -> Vec<Blob> {
    let min_side = width.min(height) as f64;
    (0..count)
        .map(|_| {
            let radius = stream.range(RADIUS.0, RADIUS.1) * min_side;
            Blob {
                center: (stream.unit() * width as f64, stream.unit() * height as f64),
                radius,
                opacity: stream.range(OPACITY.0, OPACITY.1),
                blur_sigma: BLUR_SIGMA_PER_RADIUS * radius,
                tint: TINT,
                tint_mix: TINT_MIX,
                feather: FEATHER,
            }
        })
        .collect()
}

/// The largest share of pixels `count` drops can change: their maximum total area.
pub fn max_changed_fraction(width: usize, height: usize, count: u32) -> f64 {
    let r = RADIUS.1 * width.min(height) as f64;
    f64::from(count) * std::f64::consts::PI * r * r / (width * height) as f64
}

pub fn apply(image: &mut Rgb8<'_>, count: u32, mut stream: Stream, scratch: &mut Scratch) {
    for drop in drops(image.width(), image.height(), count, &mut stream) {
        blob::apply(image, &drop, &mut scratch.floats);
    }
}

pub fn describe() -> String {
    format!(
        "semi-transparent blurred circular drops at random places, fixed per episode; COUNT in \
         {MIN_COUNT}..={MAX_COUNT}, default {DEFAULT_COUNT}; radius {}-{} of min(H, W), opacity {}-{}, \
         blur sigma {BLUR_SIGMA_PER_RADIUS} x radius, sheen {TINT_MIX} of white, edge feather \
         {FEATHER} of radius",
        RADIUS.0, RADIUS.1, OPACITY.0, OPACITY.1
    )
}

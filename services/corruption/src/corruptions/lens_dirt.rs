//! Lens dirt and smudges: grease or dust on the front element.
//!
//! Like [`super::water_drops`] but larger, softer and dark: each smudge blurs the scene behind
//! it and mixes in a grey-brown haze. Fixed per episode and camera.

use crate::corruptions::blob::{self, Blob};
use crate::corruptions::{table, Scratch, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// Grease and dust stay on the glass for the whole episode.
pub const DRAWS: Draws = Draws::PerEpisode;

/// Smudges per image, per severity.
pub const COUNT: [u32; 5] = [2, 3, 5, 7, 10];
/// Peak opacity of a smudge, per severity.
pub const OPACITY: [f64; 5] = [0.3, 0.35, 0.45, 0.5, 0.6];
/// A smudge's radius is uniform in this range, as a fraction of min(H, W).
pub const RADIUS: (f64, f64) = (0.08, 0.2);
/// Blur through a smudge: sigma = this × radius.
pub const BLUR_SIGMA_PER_RADIUS: f64 = 0.25;
/// The grime's colour and how much of it a smudge shows.
pub const TINT: [f64; 3] = [80.0, 70.0, 60.0];
pub const TINT_MIX: f64 = 0.5;
/// Smudges fade over most of their radius.
pub const FEATHER: f64 = 0.8;

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream, scratch: &mut Scratch) {
    let (width, height) = (image.width() as f64, image.height() as f64);
    let min_side = width.min(height);
    let opacity = severity.pick(&OPACITY);
    for _ in 0..severity.pick(&COUNT) {
        let radius = stream.range(RADIUS.0, RADIUS.1) * min_side;
        let smudge = Blob {
            center: (stream.unit() * width, stream.unit() * height),
            radius,
            opacity: stream.range(0.6, 1.0) * opacity,
            blur_sigma: BLUR_SIGMA_PER_RADIUS * radius,
            tint: TINT,
            tint_mix: TINT_MIX,
            feather: FEATHER,
        };
        blob::apply(image, &smudge, &mut scratch.floats);
    }
}

pub fn describe() -> String {
    format!(
        "soft dark smudges (blurred scene + grey-brown haze), fixed per episode; radius {}-{} of \
         min(H, W), blur sigma {BLUR_SIGMA_PER_RADIUS} x radius; count {}; peak opacity {} \
         (each smudge 0.6-1 x that)",
        RADIUS.0,
        RADIUS.1,
        table(&COUNT),
        table(&OPACITY)
    )
}

//! Contrast: a washed-out image (haze, flare, a cheap sensor's compressed range).
//!
//! Every value moves toward the frame's mean intensity: `mean + factor * (v - mean)`.

use crate::corruptions::tone::apply_curve;
use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::Draws;

/// A fixed tone curve around the frame's mean: nothing to draw.
pub const DRAWS: Draws = Draws::Never;

/// Factor the deviation from the mean is scaled by, per severity (1 would be unchanged).
pub const SEVERITY: [f64; 5] = [0.75, 0.6, 0.45, 0.3, 0.2];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity) {
    let total: u64 = image.data().iter().map(|&v| u64::from(v)).sum();
    let mean = total as f64 / image.data().len() as f64 / 255.0;
    let factor = severity.pick(&SEVERITY);
    apply_curve(image, |v| mean + factor * (v - mean));
}

pub fn describe() -> String {
    format!(
        "scales each value's distance from the frame's mean; factor {}",
        table(&SEVERITY)
    )
}

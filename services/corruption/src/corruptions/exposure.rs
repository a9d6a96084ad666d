//! Exposure: an underexposed frame (too short a shutter, too small an aperture, low light).
//!
//! The loss is applied in linear light, as the sensor sees it: decode the display gamma (2.2),
//! scale by 2^-stops, re-encode. Shadows crush to black the way they do on a real camera,
//! which a plain darkening in gamma space would not reproduce.

use crate::corruptions::tone::apply_curve;
use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::Draws;

/// A fixed tone curve in linear light: nothing to draw.
pub const DRAWS: Draws = Draws::Never;

/// Stops of underexposure, per severity.
pub const SEVERITY: [f64; 5] = [0.5, 1.0, 1.5, 2.0, 3.0];
/// The display gamma assumed for decoding to linear light.
pub const GAMMA: f64 = 2.2;

pub fn apply(image: &mut Rgb8<'_>, severity: Severity) {
    let gain = 2f64.powf(-severity.pick(&SEVERITY));
    apply_curve(image, |v| (v.powf(GAMMA) * gain).powf(1.0 / GAMMA));
}

pub fn describe() -> String {
    format!(
        "underexposure in linear light (gamma {GAMMA}), darker; stops {}",
        table(&SEVERITY)
    )
}

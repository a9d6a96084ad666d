//! Brightness: a flat lift of every intensity (glare, auto-gain overshoot), clipped at white.

use crate::corruptions::tone::apply_curve;
use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::Draws;

/// A fixed tone curve: nothing to draw.
pub const DRAWS: Draws = Draws::Never;

/// Offset added on the [0, 1] scale, per severity.
pub const SEVERITY: [f64; 5] = [0.1, 0.2, 0.3, 0.4, 0.5];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity) {
    let lift = severity.pick(&SEVERITY);
    apply_curve(image, |v| v + lift);
}

pub fn describe() -> String {
    format!(
        "adds an offset to every channel, clipped (brighter); offset on [0, 1] {}",
        table(&SEVERITY)
    )
}

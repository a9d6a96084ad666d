//! Salt-and-pepper noise: impulse noise from bit errors in transmission or readout.
//!
//! Each step, every pixel independently turns black (pepper) or white (salt) with equal odds,
//! with total probability the severity's share.

use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// Bit errors strike each readout independently.
pub const DRAWS: Draws = Draws::PerStep;

/// Probability that a pixel is hit, per severity.
pub const SEVERITY: [f64; 5] = [0.01, 0.02, 0.05, 0.1, 0.2];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream) {
    // Compare raw 64-bit draws against integer thresholds: no float work per pixel.
    let p = severity.pick(&SEVERITY);
    let pepper = (p / 2.0 * u64::MAX as f64) as u64;
    let salt = (p * u64::MAX as f64) as u64;
    for pixel in image.data_mut().chunks_exact_mut(3) {
        let draw = stream.next_u64();
        if draw < pepper {
            pixel.fill(0);
        } else if draw < salt {
            pixel.fill(255);
        }
    }
}

pub fn describe() -> String {
    format!(
        "pixels turned black or white (even odds), fresh every step; probability per pixel {}",
        table(&SEVERITY)
    )
}

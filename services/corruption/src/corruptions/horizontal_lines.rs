//! Horizontal lines: scan-line artifacts of interlaced transmission, rolling shutter or
//! electromagnetic interference.
//!
//! Exactly `round(fraction * H)` distinct rows, chosen uniformly at random each step, are set to
//! black: the paper's 20 % ("low") and 50 % ("high") settings cover exactly that share of rows,
//! not that share in expectation.

use crate::corruptions::{Interval, Scratch};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// Interference and interlacing hit other rows on every frame.
pub const DRAWS: Draws = Draws::PerStep;

/// The paper's low-intensity setting (its high one is `horizontal-lines:0.5`).
pub const DEFAULT_FRACTION: f64 = 0.2;
/// The shares of rows a spec may ask for: none to all.
pub const FRACTION_RANGE: Interval = Interval::closed(0.0, 1.0);

/// How many of `height` rows a fraction covers.
pub fn row_count(height: usize, fraction: f64) -> usize {
    ((fraction * height as f64).round() as usize).min(height)
}

pub fn apply(image: &mut Rgb8<'_>, fraction: f64, mut stream: Stream, scratch: &mut Scratch) {
    let count = row_count(image.height(), fraction);
    let rows = stream.choose_exact(image.height(), count, &mut scratch.indices);
    for &y in rows {
        image.row_mut(y).fill(0);
    }
}

pub fn describe() -> String {
    format!(
        "black rows at random positions covering exactly round(FRACTION * H) rows; FRACTION in \
         {FRACTION_RANGE}, default {DEFAULT_FRACTION} (the paper uses 0.2 and 0.5); fresh every step"
    )
}

//! Centered square: a catastrophic sensor failure over the primary interaction zone.
//!
//! Manipulation scenes put the workspace and the object of interest at the image centre, so
//! the paper blacks out a square there. The paper gives no size; ours is a documented default,
//! [`DEFAULT_SIDE`] of the shorter side. The square is the same on every frame (it needs no
//! draws), which is what a dead sensor region does.

use crate::corruptions::Interval;
use crate::frame::Rgb8;
use crate::rng::Draws;

/// A dead sensor region is the same on every frame: nothing to draw.
pub const DRAWS: Draws = Draws::Never;

/// Side of the square as a fraction of min(H, W): 0.3, i.e. 9 % of a square image's area.
pub const DEFAULT_SIDE: f64 = 0.3;
/// The sides a spec may ask for: any share of min(H, W) up to all of it, but not none.
pub const SIDE_RANGE: Interval = Interval::left_open(0.0, 1.0);

/// The square's top-left corner and side in pixels: `round(side * min(H, W))`, at least one
/// pixel, centred (when the margins are odd, the extra pixel goes right and below).
pub fn bounds(width: usize, height: usize, side: f64) -> (usize, usize, usize) {
    let min_side = width.min(height);
    let pixels = ((side * min_side as f64).round() as usize).clamp(1, min_side);
    ((width - pixels) / 2, (height - pixels) / 2, pixels)
}

pub fn apply(image: &mut Rgb8<'_>, side: f64) {
    let (x0, y0, pixels) = bounds(image.width(), image.height(), side);
    for y in y0..y0 + pixels {
        image.row_mut(y)[x0 * 3..(x0 + pixels) * 3].fill(0);
    }
}

pub fn describe() -> String {
    format!(
        "black square at the image centre; SIDE = fraction of min(H, W), in {SIDE_RANGE}, default \
         {DEFAULT_SIDE}; fixed for every frame"
    )
}

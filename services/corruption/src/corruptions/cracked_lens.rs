//! Cracked lens: fracture lines across the front glass after an impact.
//!
//! Each crack starts at an impact point and sends several jagged rays outward (a random walk
//! of short straight segments). Cracked glass scatters light, so crack pixels turn bright,
//! with a darker pixel beside them where the edge shadows. Fixed per episode and camera.

use crate::corruptions::{table, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// The cracks are in the glass: they do not move between frames.
pub const DRAWS: Draws = Draws::PerEpisode;

/// Impact points, per severity.
pub const COUNT: [u32; 5] = [1, 2, 3, 5, 8];
/// Rays from each impact point: uniform in this range (inclusive).
pub const RAYS: (usize, usize) = (3, 6);
/// A ray's total length, as a fraction of min(H, W): uniform in this range.
pub const RAY_LENGTH: (f64, f64) = (0.15, 0.6);
/// A ray turns by up to this many radians every segment.
pub const JITTER: f64 = 0.5;
/// Length of one straight segment, as a fraction of min(H, W).
pub const SEGMENT: f64 = 0.03;
/// How much of a crack pixel is the scattered light (near white).
pub const CRACK_MIX: f64 = 0.7;

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream) {
    let (width, height) = (image.width() as f64, image.height() as f64);
    let min_side = width.min(height);
    for _ in 0..severity.pick(&COUNT) {
        let origin = (stream.unit() * width, stream.unit() * height);
        let rays = RAYS.0 + stream.below(RAYS.1 - RAYS.0 + 1);
        for ray in 0..rays {
            // Spread the rays around the circle, each with some randomness.
            let mut angle = std::f64::consts::TAU * (ray as f64 + stream.unit()) / rays as f64;
            let mut left = stream.range(RAY_LENGTH.0, RAY_LENGTH.1) * min_side;
            let mut at = origin;
            while left > 0.0 {
                let step = (SEGMENT * min_side).min(left).max(1.0);
                let next = (at.0 + step * angle.cos(), at.1 + step * angle.sin());
                draw_segment(image, at, next);
                at = next;
                left -= step;
                angle += stream.range(-JITTER, JITTER);
            }
        }
    }
}

/// A one-pixel bright line from `a` to `b`, shadowed by a dark pixel below each point.
fn draw_segment(image: &mut Rgb8<'_>, a: (f64, f64), b: (f64, f64)) {
    let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        blend(image, x, y, 235.0, CRACK_MIX);
        blend(image, x, y + 1.0, 20.0, 0.4);
    }
}

fn blend(image: &mut Rgb8<'_>, x: f64, y: f64, target: f64, mix: f64) {
    if x < 0.0 || y < 0.0 || x >= image.width() as f64 || y >= image.height() as f64 {
        return;
    }
    let at = image.offset(x as usize, y as usize);
    for value in &mut image.data_mut()[at..at + 3] {
        *value = (f64::from(*value) * (1.0 - mix) + target * mix).round() as u8;
    }
}

pub fn describe() -> String {
    format!(
        "jagged bright crack lines radiating from impact points, fixed per episode; {}-{} rays \
         each {}-{} of min(H, W) long; impact points {}",
        RAYS.0,
        RAYS.1,
        RAY_LENGTH.0,
        RAY_LENGTH.1,
        table(&COUNT)
    )
}

//! Motion blur: the camera (often on the wrist) moves during the exposure.
//!
//! Each pixel becomes the mean of samples along a line through it: the blur length scales with
//! the image, the direction is drawn afresh each step (the arm moves differently every step).
//! Samples past the border repeat the edge pixel.

use crate::corruptions::{table, Scratch, Severity};
use crate::frame::Rgb8;
use crate::rng::Stream;

/// Blur length as a fraction of min(H, W), per severity (an odd number of samples, at least 3,
/// so the kernel is centred on the pixel).
pub const SEVERITY: [f64; 5] = [0.01, 0.02, 0.035, 0.05, 0.08];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream, scratch: &mut Scratch) {
    let (width, height) = (image.width(), image.height());
    let taps = ((severity.pick(&SEVERITY) * image.min_side() as f64).round() as usize | 1).max(3);
    let angle = stream.unit() * std::f64::consts::PI;
    let (dx, dy) = (angle.cos(), angle.sin());

    let Scratch { bytes, sums, .. } = scratch;
    bytes.clear();
    bytes.extend_from_slice(image.data());
    sums.clear();
    sums.resize(bytes.len(), 0);
    // Samples fall between pixels; bilinear weights (in 1/256ths) are the same for every pixel
    // of one tap, so each tap is four weighted, shifted copies of the image. Sub-pixel sampling
    // keeps every direction distinct even when the blur is only a few pixels long.
    for tap in 0..taps {
        let t = tap as f64 - (taps - 1) as f64 / 2.0;
        let (fx, fy) = (t * dx, t * dy);
        let (ox, oy) = (fx.floor(), fy.floor());
        let (ax, ay) = (fx - ox, fy - oy);
        let w11 = (ax * ay * 256.0).round() as u32;
        let w10 = ((ax * (1.0 - ay)) * 256.0).round() as u32;
        let w01 = (((1.0 - ax) * ay) * 256.0).round() as u32;
        let w00 = 256 - w11 - w10 - w01;
        let (ox, oy) = (ox as isize, oy as isize);
        for (sx, sy, weight) in [(0, 0, w00), (1, 0, w10), (0, 1, w01), (1, 1, w11)] {
            if weight > 0 {
                add_shifted(bytes, sums, width, height, (ox + sx, oy + sy), weight);
            }
        }
    }
    let total = 256 * taps as u32;
    for (out, &sum) in image.data_mut().iter_mut().zip(sums.iter()) {
        *out = ((sum + total / 2) / total) as u8;
    }
}

/// `sums += weight * src shifted by offset`, edges repeated.
fn add_shifted(
    src: &[u8],
    sums: &mut [u32],
    width: usize,
    height: usize,
    (ox, oy): (isize, isize),
    weight: u32,
) {
    let stride = width * 3;
    for y in 0..height {
        let sy = (y as isize + oy).clamp(0, height as isize - 1) as usize;
        let src = &src[sy * stride..(sy + 1) * stride];
        let dst = &mut sums[y * stride..(y + 1) * stride];
        for x in 0..width {
            let sx = (x as isize + ox).clamp(0, width as isize - 1) as usize;
            for c in 0..3 {
                dst[x * 3 + c] += weight * u32::from(src[sx * 3 + c]);
            }
        }
    }
}

pub fn describe() -> String {
    format!(
        "linear motion blur, direction fresh every step; length as a fraction of min(H, W) {}",
        table(&SEVERITY)
    )
}

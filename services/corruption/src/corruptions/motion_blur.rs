//! Motion blur: the camera (often on the wrist) moves during the exposure.
//!
//! Each pixel becomes the mean of samples along a line through it: the blur length scales with
//! the image, the direction is drawn afresh each step (the arm moves differently every step).
//! Samples past the border repeat the edge pixel.
//!
//! Samples fall between pixels and are read bilinearly, with weights in 1/256ths that are the
//! same for every pixel of one tap: the blur is a fixed integer kernel over whole-pixel offsets.
//! [`kernel`] builds it, merging the taps that read the same offset (neighbouring taps share
//! corners), and [`apply`] runs it one output row at a time: each kernel entry is one
//! multiply-add of a source row (from a copy padded with the edge pixels, so no bounds checks
//! per pixel) into a row of sums that stays in L1. The result is bit-identical to summing every
//! tap's four bilinear samples per pixel ([`tests::the_fast_path_matches_the_definition`]).
//!
//! The line is at a random angle, so the kernel is neither separable nor a box and a
//! running-sum filter would change the sampling; merging and vectorising is what applies.

use crate::corruptions::{table, Scratch, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// The camera moves differently during every exposure.
pub const DRAWS: Draws = Draws::PerStep;

/// Blur length as a fraction of min(H, W), per severity (an odd number of samples, at least 3,
/// so the kernel is centred on the pixel).
pub const SEVERITY: [f64; 5] = [0.01, 0.02, 0.035, 0.05, 0.08];

/// One entry of the integer kernel: source offset (x, y) in pixels and its weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Tap {
    pub dy: isize,
    pub dx: isize,
    pub weight: u32,
}

/// Number of samples along the line for this image and severity.
pub fn tap_count(image: &Rgb8<'_>, severity: Severity) -> usize {
    ((severity.pick(&SEVERITY) * image.min_side() as f64).round() as usize | 1).max(3)
}

/// The bilinear weights (in 1/256ths, summing to 256) of a sample at fractional offset
/// (ax, ay) from its top-left pixel: `[w00, w10, w01, w11]`.
fn bilinear(ax: f64, ay: f64) -> [u32; 4] {
    let mut w11 = (ax * ay * 256.0).round() as u32;
    let w10 = ((ax * (1.0 - ay)) * 256.0).round() as u32;
    let w01 = (((1.0 - ax) * ay) * 256.0).round() as u32;
    // Rounded separately, the three can exceed 256 when (ax, ay) is near (1, 1); the excess
    // (at most 1) comes off the largest, so every tap still weighs exactly 256.
    w11 -= (w11 + w10 + w01).saturating_sub(256);
    [256 - w11 - w10 - w01, w10, w01, w11]
}

/// The kernel of `taps` samples along direction (dx, dy), merged by offset and sorted by
/// (dy, dx), into `out`. Its weights sum to `256 * taps`.
pub fn kernel(taps: usize, (dx, dy): (f64, f64), out: &mut Vec<Tap>) {
    out.clear();
    for tap in 0..taps {
        let t = tap as f64 - (taps - 1) as f64 / 2.0;
        let (fx, fy) = (t * dx, t * dy);
        let (ox, oy) = (fx.floor(), fy.floor());
        let weights = bilinear(fx - ox, fy - oy);
        let (ox, oy) = (ox as isize, oy as isize);
        for ((sx, sy), weight) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().zip(weights) {
            if weight > 0 {
                out.push(Tap {
                    dy: oy + sy,
                    dx: ox + sx,
                    weight,
                });
            }
        }
    }
    out.sort_unstable();
    out.dedup_by(|later, kept| {
        let same = (later.dy, later.dx) == (kept.dy, kept.dx);
        if same {
            kept.weight += later.weight;
        }
        same
    });
}

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream, scratch: &mut Scratch) {
    let taps = tap_count(image, severity);
    let angle = stream.unit() * std::f64::consts::PI;
    blur(image, taps, angle, scratch);
}

/// Blurs with `taps` samples along `angle` (radians from the x axis, y down).
fn blur(image: &mut Rgb8<'_>, taps: usize, angle: f64, scratch: &mut Scratch) {
    let (width, height) = (image.width(), image.height());
    let Scratch {
        bytes,
        sums,
        taps: entries,
        ..
    } = scratch;
    kernel(taps, (angle.cos(), angle.sin()), entries);
    let pad = entries
        .iter()
        .map(|t| t.dx.unsigned_abs())
        .max()
        .unwrap_or(0);

    // The source, each row padded on both sides with `pad` copies of its edge pixel.
    let stride = width * 3;
    let padded = (width + 2 * pad) * 3;
    bytes.clear();
    bytes.reserve(padded * height);
    for row in image.data().chunks_exact(stride) {
        for _ in 0..pad {
            bytes.extend_from_slice(&row[..3]);
        }
        bytes.extend_from_slice(row);
        for _ in 0..pad {
            bytes.extend_from_slice(&row[stride - 3..]);
        }
    }

    let divide = Divider::new(256 * taps as u32);
    sums.clear();
    sums.resize(stride, 0);
    for (y, out) in image.data_mut().chunks_exact_mut(stride).enumerate() {
        sums.fill(0);
        for tap in entries.iter() {
            let sy = (y as isize + tap.dy).clamp(0, height as isize - 1) as usize;
            let start = sy * padded + (pad as isize + tap.dx) as usize * 3;
            let src = &bytes[start..start + stride];
            let weight = tap.weight;
            for (sum, &value) in sums.iter_mut().zip(src) {
                *sum += weight * u32::from(value);
            }
        }
        for (value, &sum) in out.iter_mut().zip(sums.iter()) {
            *value = divide.rounded(sum) as u8;
        }
    }
}

/// Rounded division of a kernel sum by the kernel's total weight `d`, as one multiply and a
/// shift (there is no vector integer division).
///
/// A sum never exceeds `255 * d`, so `n = sum + d / 2 < 256 d`. With `2^s >= 256 d²` and
/// `m = ceil(2^s / d)`, `n * m / 2^s = n / d + e` with `0 <= e < n / 2^s < 1 / d`, which never
/// carries `n / d` past the next integer: `(n * m) >> s == n / d` exactly. For `d < 2^20`
/// (a blur of up to 4096 taps) `s <= 48` and `n * m < 2^58` fits a `u64`.
#[derive(Debug, Clone, Copy)]
struct Divider {
    half: u32,
    multiplier: u64,
    shift: u32,
}

impl Divider {
    fn new(d: u32) -> Self {
        debug_assert!((1..1 << 20).contains(&d));
        let bits = u32::BITS - (d - 1).leading_zeros(); // ceil(log2 d)
        let shift = 8 + 2 * bits;
        Self {
            half: d / 2,
            multiplier: (1u64 << shift).div_ceil(u64::from(d)),
            shift,
        }
    }

    /// `(sum + d / 2) / d` for `sum <= 255 * d`.
    fn rounded(&self, sum: u32) -> u32 {
        ((u64::from(sum + self.half) * self.multiplier) >> self.shift) as u32
    }
}

pub fn describe() -> String {
    format!(
        "linear motion blur, direction fresh every step; length as a fraction of min(H, W) {}",
        table(&SEVERITY)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    /// The definition: every tap's four bilinear samples, clamped at the border, per pixel.
    fn reference(image: &[u8], width: usize, height: usize, taps: usize, angle: f64) -> Vec<u8> {
        let (dx, dy) = (angle.cos(), angle.sin());
        let total = 256 * taps as u32;
        let at = |x: isize, y: isize, c: usize| {
            let x = x.clamp(0, width as isize - 1) as usize;
            let y = y.clamp(0, height as isize - 1) as usize;
            u32::from(image[(y * width + x) * 3 + c])
        };
        let mut out = vec![0; image.len()];
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    let mut sum = 0;
                    for tap in 0..taps {
                        let t = tap as f64 - (taps - 1) as f64 / 2.0;
                        let (fx, fy) = (t * dx, t * dy);
                        let (ox, oy) = (fx.floor(), fy.floor());
                        let w = bilinear(fx - ox, fy - oy);
                        let (px, py) = (x as isize + ox as isize, y as isize + oy as isize);
                        sum += w[0] * at(px, py, c)
                            + w[1] * at(px + 1, py, c)
                            + w[2] * at(px, py + 1, c)
                            + w[3] * at(px + 1, py + 1, c);
                    }
                    out[(y * width + x) * 3 + c] = ((sum + total / 2) / total) as u8;
                }
            }
        }
        out
    }

    #[test]
    fn the_fast_path_matches_the_definition() {
        let (width, height) = (37, 23);
        let mut stream = Stream::from_words(&[5]);
        let clean: Vec<u8> = (0..width * height * 3)
            .map(|_| stream.below(256) as u8)
            .collect();
        for (i, level) in (1..=5).cycle().take(40).enumerate() {
            let level: u8 = level;
            let severity = Severity::new(level).unwrap();
            let mut data = clean.clone();
            let mut image = Rgb8::new(width, height, &mut data).unwrap();
            // Longer blurs than the table gives at this size too, up to past the image.
            let taps = (tap_count(&image, severity) + 6 * i) | 1;
            let angle = match i {
                // Along the axes and the diagonal, then random.
                0 => 0.0,
                1 => std::f64::consts::FRAC_PI_2,
                2 => std::f64::consts::FRAC_PI_4,
                _ => Stream::from_words(&[i as u64]).unit() * std::f64::consts::PI,
            };
            blur(&mut image, taps, angle, &mut Scratch::default());
            assert!(
                data == reference(&clean, width, height, taps, angle),
                "{taps} taps at {angle}"
            );
        }
    }

    #[test]
    fn bilinear_weights_always_sum_to_256() {
        let mut stream = Stream::from_words(&[9]);
        for _ in 0..100_000 {
            let w = bilinear(stream.unit(), stream.unit());
            assert_eq!(w.iter().sum::<u32>(), 256, "{w:?}");
        }
        assert_eq!(bilinear(0.99, 0.99).iter().sum::<u32>(), 256);
    }

    #[test]
    fn the_divider_is_exact() {
        for d in (768..5000).chain([256 * 39, 256 * 1311, (1 << 20) - 1]) {
            let divide = Divider::new(d);
            for sum in (0..=255 * d).step_by(1 + d as usize / 97).chain([255 * d]) {
                assert_eq!(divide.rounded(sum), (sum + d / 2) / d, "{sum} / {d}");
            }
        }
    }
}

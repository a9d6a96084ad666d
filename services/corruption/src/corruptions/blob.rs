//! Soft, blurred circular blobs: the shared machinery of water drops and lens dirt.
//!
//! A blob is what a contaminant on the lens does to the light through it: inside a circle the
//! scene is seen blurred (the contaminant is out of focus and refracts), tinted by the
//! contaminant's colour, and mixed with the sharp image at the blob's opacity. The edge fades
//! smoothly over the outer `feather` share of the radius. Pixels outside the circle are never
//! touched, which bounds the share of changed pixels by the blobs' total area.
//!
//! The blur is three passes of a running-sum box filter, the classic constant-time
//! approximation of a Gaussian (Wells, 1986), computed only over the blob's bounding box.

use crate::frame::Rgb8;

/// One blob, in pixels and [0, 1] weights.
#[derive(Debug, Clone, Copy)]
pub struct Blob {
    pub center: (f64, f64),
    pub radius: f64,
    /// Peak mixing weight of the blob over the scene.
    pub opacity: f64,
    /// Standard deviation of the Gaussian blur seen through the blob, in pixels.
    pub blur_sigma: f64,
    /// The contaminant's colour, and how much of it (vs the blurred scene) the blob shows.
    pub tint: [f64; 3],
    pub tint_mix: f64,
    /// Share of the radius over which the edge fades out.
    pub feather: f64,
}

/// Draws `blob` onto `image`, using `patch` as scratch space.
pub fn apply(image: &mut Rgb8<'_>, blob: &Blob, patch: &mut Vec<f32>) {
    let (width, height) = (image.width() as f64, image.height() as f64);
    let (cx, cy) = blob.center;
    let r = blob.radius.max(0.5);
    // Box radius whose three passes match the requested sigma: width² = 12σ²/3 + 1.
    let box_radius = ((((4.0 * blob.blur_sigma * blob.blur_sigma) + 1.0).sqrt() - 1.0) / 2.0)
        .round()
        .max(1.0) as usize;
    let margin = 3.0 * box_radius as f64;
    let clip = |v: f64, hi: f64| v.clamp(0.0, hi - 1.0) as usize;
    // The circle's box, and the wider box the blur reads from.
    let (x0, x1) = (clip((cx - r).floor(), width), clip((cx + r).ceil(), width));
    let (y0, y1) = (
        clip((cy - r).floor(), height),
        clip((cy + r).ceil(), height),
    );
    let (bx0, bx1) = (
        clip((cx - r - margin).floor(), width),
        clip((cx + r + margin).ceil(), width),
    );
    let (by0, by1) = (
        clip((cy - r - margin).floor(), height),
        clip((cy + r + margin).ceil(), height),
    );
    let (pw, ph) = (bx1 - bx0 + 1, by1 - by0 + 1);

    patch.clear();
    patch.resize(pw * ph * 3 * 2, 0.0);
    let (blurred, tmp) = patch.split_at_mut(pw * ph * 3);
    for y in 0..ph {
        let src = image.offset(bx0, by0 + y);
        let row = &image.data()[src..src + pw * 3];
        for (dst, &value) in blurred[y * pw * 3..(y + 1) * pw * 3].iter_mut().zip(row) {
            *dst = f32::from(value);
        }
    }
    for _ in 0..3 {
        box_pass(blurred, tmp, pw, ph, box_radius, Axis::Rows);
        box_pass(tmp, blurred, pw, ph, box_radius, Axis::Columns);
    }

    let inner = r * (1.0 - blob.feather.clamp(0.0, 1.0));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
            if d >= r {
                continue;
            }
            let edge = if d <= inner {
                1.0
            } else {
                let t = (r - d) / (r - inner);
                t * t * (3.0 - 2.0 * t)
            };
            let weight = blob.opacity * edge;
            let at = image.offset(x, y);
            let from = ((y - by0) * pw + (x - bx0)) * 3;
            let data = image.data_mut();
            for c in 0..3 {
                let seen = f64::from(blurred[from + c]) * (1.0 - blob.tint_mix)
                    + blob.tint[c] * blob.tint_mix;
                let value = f64::from(data[at + c]) * (1.0 - weight) + seen * weight;
                data[at + c] = value.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[derive(Clone, Copy)]
enum Axis {
    Rows,
    Columns,
}

/// One box-filter pass along rows or columns of a `w`×`h` RGB f32 patch, edges clamped.
fn box_pass(src: &[f32], dst: &mut [f32], w: usize, h: usize, radius: usize, axis: Axis) {
    let (lines, len, step, line_step) = match axis {
        Axis::Rows => (h, w, 3, w * 3),
        Axis::Columns => (w, h, w * 3, 3),
    };
    let norm = 1.0 / (2 * radius + 1) as f32;
    for line in 0..lines {
        for c in 0..3 {
            let base = line * line_step + c;
            let at = |i: isize| src[base + (i.clamp(0, len as isize - 1) as usize) * step];
            let r = radius as isize;
            let mut sum: f32 = (-r..=r).map(at).sum();
            for i in 0..len as isize {
                dst[base + i as usize * step] = sum * norm;
                sum += at(i + r + 1) - at(i - r);
            }
        }
    }
}

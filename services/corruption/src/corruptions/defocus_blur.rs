//! Defocus blur: the scene is out of the lens's depth of field.
//!
//! A defocused point spreads into a disk (the lens aperture), so each pixel becomes the mean of
//! a disk around it. Row prefix sums make that O(radius) per pixel instead of O(radius²).
//! The disk is clipped at the image border. It needs no draws.

use crate::corruptions::{table, Scratch, Severity};
use crate::frame::Rgb8;
use crate::rng::Draws;

/// The focus error is a fixed setting: nothing to draw.
pub const DRAWS: Draws = Draws::Never;

/// Disk radius as a fraction of min(H, W), per severity (at least 1 px).
pub const SEVERITY: [f64; 5] = [0.005, 0.01, 0.015, 0.025, 0.035];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, scratch: &mut Scratch) {
    let (width, height) = (image.width(), image.height());
    let radius = ((severity.pick(&SEVERITY) * image.min_side() as f64).round() as isize).max(1);

    // prefix[(y * (width + 1) + x) * 3 + c] = sum of row y, channel c, over columns < x.
    let prefix = &mut scratch.sums;
    prefix.clear();
    prefix.resize((width + 1) * height * 3, 0);
    for y in 0..height {
        let row = &image.data()[y * width * 3..(y + 1) * width * 3];
        let base = y * (width + 1) * 3;
        for x in 0..width {
            for c in 0..3 {
                prefix[base + (x + 1) * 3 + c] =
                    prefix[base + x * 3 + c] + u32::from(row[x * 3 + c]);
            }
        }
    }
    // Half-widths of the disk's rows, computed once.
    let spans: Vec<isize> = (-radius..=radius)
        .map(|dy| (((radius * radius - dy * dy) as f64).sqrt()).floor() as isize)
        .collect();

    let data = image.data_mut();
    for y in 0..height as isize {
        for x in 0..width as isize {
            let mut sum = [0u32; 3];
            let mut count = 0u32;
            for (dy, &half) in (-radius..=radius).zip(&spans) {
                let sy = y + dy;
                if sy < 0 || sy >= height as isize {
                    continue;
                }
                let x0 = (x - half).max(0) as usize;
                let x1 = ((x + half) as usize).min(width - 1) + 1;
                let base = sy as usize * (width + 1) * 3;
                for c in 0..3 {
                    sum[c] += prefix[base + x1 * 3 + c] - prefix[base + x0 * 3 + c];
                }
                count += (x1 - x0) as u32;
            }
            let at = (y as usize * width + x as usize) * 3;
            for c in 0..3 {
                data[at + c] = ((sum[c] + count / 2) / count) as u8;
            }
        }
    }
}

pub fn describe() -> String {
    format!(
        "disk (aperture) blur, the same every frame; radius as a fraction of min(H, W) {}",
        table(&SEVERITY)
    )
}

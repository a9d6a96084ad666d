//! Tone curves applied through a 256-entry lookup table: one table build, one load per byte.

use crate::frame::Rgb8;

/// Maps every byte of `image` through `curve`, a function on the [0, 1] scale.
pub fn apply_curve(image: &mut Rgb8<'_>, curve: impl Fn(f64) -> f64) {
    let mut lut = [0u8; 256];
    for (value, entry) in lut.iter_mut().enumerate() {
        *entry = (curve(value as f64 / 255.0) * 255.0)
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    for byte in image.data_mut() {
        *byte = lut[usize::from(*byte)];
    }
}

//! Gaussian noise: electronic sensor noise (low light, high ISO, thermal interference).
//!
//! Zero-mean noise of standard deviation `std` on the [0, 1] scale (the paper's 0.20), drawn
//! independently for every pixel and channel, added, rounded and clipped to [0, 255]. It is
//! drawn afresh each step, as real sensor noise is.

use crate::frame::Rgb8;
use crate::rng::Stream;

/// The paper's standard deviation, on the [0, 1] intensity scale.
pub const DEFAULT_STD: f64 = 0.2;

pub fn apply(image: &mut Rgb8<'_>, std: f64, mut stream: Stream) {
    let scale = std * 255.0;
    let add = |value: &mut u8, noise: f64| {
        *value = (f64::from(*value) + noise * scale)
            .round()
            .clamp(0.0, 255.0) as u8;
    };
    // Box–Muller yields pairs; consume both.
    let mut pairs = image.data_mut().chunks_exact_mut(2);
    for pair in &mut pairs {
        let (a, b) = stream.normal_pair();
        add(&mut pair[0], a);
        add(&mut pair[1], b);
    }
    if let [last] = pairs.into_remainder() {
        add(last, stream.normal_pair().0);
    }
}

pub fn describe() -> String {
    format!(
        "zero-mean Gaussian noise per pixel and channel, clipped; STD on the [0, 1] scale, in \
         (0, 1], default {DEFAULT_STD} (the paper's); fresh every step"
    )
}

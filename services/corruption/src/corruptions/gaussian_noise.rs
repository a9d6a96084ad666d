//! Gaussian noise: electronic sensor noise (low light, high ISO, thermal interference).
//!
//! Zero-mean noise of standard deviation `std` on the [0, 1] scale (the paper's 0.20), drawn
//! independently for every pixel and channel, added, rounded and clipped to [0, 255]. It is
//! drawn afresh each step, as real sensor noise is.
//!
//! How it is drawn (a table method): a noise value is the standard normal quantile at one of 2^16
//! equally likely levels, `Φ⁻¹((i + ½) / 2^16)`, picked by 16 bits of the step's stream, so one
//! 64-bit draw serves four bytes and no transcendental function runs per pixel. The levels, already
//! scaled by `std · 255` and rounded, are a table of 2^16 `i16` offsets, built once per standard
//! deviation (kept in [`Scratch`]; 2^15 quantile evaluations) and mirrored so the noise is exactly
//! zero-mean. The distribution is the normal one truncated at ±4.33 σ (the outer levels; a tail of
//! probability 1.5·10⁻⁵ beyond them) and resolved to 4·10⁻⁵ σ near the mean, far finer than the
//! rounding to whole intensity levels that follows.

use std::fmt;

use crate::corruptions::{Interval, Scratch};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// Sensor noise is independent from one exposure to the next.
pub const DRAWS: Draws = Draws::PerStep;

/// The paper's standard deviation, on the [0, 1] intensity scale.
pub const DEFAULT_STD: f64 = 0.2;
/// The standard deviations a spec may ask for: above zero (zero is no noise), at most the
/// whole intensity range.
pub const STD_RANGE: Interval = Interval::left_open(0.0, 1.0);

/// Bits of a draw that pick a level; a 64-bit draw serves `64 / LEVEL_BITS` bytes.
const LEVEL_BITS: u32 = 16;
pub const LEVELS: usize = 1 << LEVEL_BITS;

pub fn apply(image: &mut Rgb8<'_>, std: f64, mut stream: Stream, scratch: &mut Scratch) {
    let offsets = scratch.noise.for_std(std);
    let add = |value: &mut u8, bits: u64| {
        // A u16 index into a 2^16 table: no bounds check.
        let offset = offsets[usize::from(bits as u16)];
        *value = (i16::from(*value) + offset).clamp(0, 255) as u8;
    };
    let mut quads = image.data_mut().chunks_exact_mut(4);
    for quad in &mut quads {
        let bits = stream.next_u64();
        for (k, value) in quad.iter_mut().enumerate() {
            add(value, bits >> (LEVEL_BITS * k as u32));
        }
    }
    let rest = quads.into_remainder();
    if !rest.is_empty() {
        let bits = stream.next_u64();
        for (k, value) in rest.iter_mut().enumerate() {
            add(value, bits >> (LEVEL_BITS * k as u32));
        }
    }
}

/// The per-level offsets `round(Φ⁻¹((i + ½) / 2^16) · std · 255)` for the last `std` asked.
pub struct Offsets {
    std: Option<f64>,
    table: Box<[i16; LEVELS]>,
}

impl Default for Offsets {
    fn default() -> Self {
        Self {
            std: None,
            table: Box::new([0; LEVELS]),
        }
    }
}

impl Offsets {
    /// The table for `std` (in (0, 1]), rebuilt only when `std` changes.
    pub fn for_std(&mut self, std: f64) -> &[i16; LEVELS] {
        if self.std != Some(std) {
            let scale = std * 255.0;
            for i in 0..LEVELS / 2 {
                let p = (i as f64 + 0.5) / LEVELS as f64;
                let offset = (normal_quantile(p) * scale).round() as i16;
                self.table[i] = offset;
                self.table[LEVELS - 1 - i] = -offset;
            }
            self.std = Some(std);
        }
        &self.table
    }
}

impl fmt::Debug for Offsets {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Offsets")
            .field("std", &self.std)
            .field("levels", &self.table.len())
            .finish()
    }
}

/// The standard normal quantile Φ⁻¹(p) for p in (0, 1): Acklam's rational approximation
/// (relative error below 1.2·10⁻⁹), central region and tails.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const LOW: f64 = 0.024_25;
    let tail = |p: f64| {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail(p)
    } else if p > 1.0 - LOW {
        -tail(1.0 - p)
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

pub fn describe() -> String {
    format!(
        "zero-mean Gaussian noise per pixel and channel, clipped; STD on the [0, 1] scale, in \
         {STD_RANGE}, default {DEFAULT_STD} (the paper's); fresh every step"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_known_values() {
        for (p, z) in [
            (0.5, 0.0),
            (0.841_344_746_068_543, 1.0),
            (0.975, 1.959_963_984_540_054),
            (0.001, -3.090_232_306_167_813),
            (1.0 - 1e-9, 5.997_807_015_007_686),
        ] {
            assert!((normal_quantile(p) - z).abs() < 1e-8, "Φ⁻¹({p})");
        }
    }

    #[test]
    fn the_levels_are_a_zero_mean_unit_normal() {
        let mut offsets = Offsets::default();
        // std 1 / 255 * 1000: offsets are the quantiles in thousandths of σ.
        let table = offsets.for_std(1000.0 / 255.0).to_vec();
        let n = table.len() as f64;
        let mean = table.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = table
            .iter()
            .map(|&v| (f64::from(v) / 1000.0).powi(2))
            .sum::<f64>()
            / n;
        assert_eq!(mean, 0.0);
        assert!((var - 1.0).abs() < 1e-3, "variance {var}");
        assert!(table[0] <= -4320 && table[0] >= -4330, "tail {}", table[0]);
        // A new std rebuilds it.
        assert_eq!(
            offsets.for_std(0.2)[0],
            (normal_quantile(0.5 / 65536.0) * 51.0).round() as i16
        );
    }
}

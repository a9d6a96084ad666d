//! Before/after ratios of the two corruptions that were made faster: gaussian-noise (Box–Muller
//! per pair → a 2^16-level quantile table, four levels per 64-bit draw) and motion-blur (four
//! clamped passes over the frame per tap → a merged integer kernel run row by row over an
//! edge-padded copy). `before` is the previous code, kept verbatim here.
//!
//! `cargo bench -p crt-corruption --bench speedup` (`-- --rounds N --frames N` to change the
//! sampling). The two versions alternate batch by batch, so a loaded machine slows both alike;
//! the table gives each one's median ms per frame and their ratio.

use std::hint::black_box;
use std::time::Instant;

use crt_corruption::corruptions::{Scratch, Severity};
use crt_corruption::rng::{DrawKey, Stream};
use crt_corruption::{Engine, FrameId, Rgb8};

const SIDES: [usize; 3] = [224, 360, 480];

mod before {
    use super::*;

    pub fn gaussian_noise(image: &mut Rgb8<'_>, std: f64, mut stream: Stream) {
        let scale = std * 255.0;
        let add = |value: &mut u8, noise: f64| {
            *value = (f64::from(*value) + noise * scale)
                .round()
                .clamp(0.0, 255.0) as u8;
        };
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

    pub fn motion_blur(
        image: &mut Rgb8<'_>,
        severity: Severity,
        mut stream: Stream,
        scratch: &mut Scratch,
    ) {
        let (width, height) = (image.width(), image.height());
        let taps = ((severity.pick(&crt_corruption::corruptions::motion_blur::SEVERITY)
            * image.min_side() as f64)
            .round() as usize
            | 1)
        .max(3);
        let angle = stream.unit() * std::f64::consts::PI;
        let (dx, dy) = (angle.cos(), angle.sin());
        let Scratch { bytes, sums, .. } = scratch;
        bytes.clear();
        bytes.extend_from_slice(image.data());
        sums.clear();
        sums.resize(bytes.len(), 0);
        for tap in 0..taps {
            let t = tap as f64 - (taps - 1) as f64 / 2.0;
            let (fx, fy) = (t * dx, t * dy);
            let (ox, oy) = (fx.floor(), fy.floor());
            let (ax, ay) = (fx - ox, fy - oy);
            let w11 = (ax * ay * 256.0).round() as u32;
            let w10 = ((ax * (1.0 - ay)) * 256.0).round() as u32;
            let w01 = (((1.0 - ax) * ay) * 256.0).round() as u32;
            // (The old code's `256 - w11 - w10 - w01`, wrapping as it did in release builds.)
            let w00 = 256u32.wrapping_sub(w11 + w10 + w01);
            let (ox, oy) = (ox as isize, oy as isize);
            for (sx, sy, weight) in [(0, 0, w00), (1, 0, w10), (0, 1, w01), (1, 1, w11)] {
                if weight > 0 {
                    add_shifted(bytes, sums, width, height, (ox + sx, oy + sy), weight);
                }
            }
        }
        let total = 256 * taps as u32;
        for (out, &sum) in image.data_mut().iter_mut().zip(sums.iter()) {
            *out = (sum.wrapping_add(total / 2) / total) as u8;
        }
    }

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
                    dst[x * 3 + c] = dst[x * 3 + c]
                        .wrapping_add(weight.wrapping_mul(u32::from(src[sx * 3 + c])));
                }
            }
        }
    }
}

fn scene(side: usize) -> Vec<u8> {
    (0..side * side * 3)
        .map(|i| ((i * 31 + i / (side * 3) * 17) % 251) as u8)
        .collect()
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let rounds = arg("--rounds", 15);
    let frames = arg("--frames", 8);
    println!("median ms per frame over {rounds} alternating rounds of {frames} frames each");
    println!(
        "{:<20} {:>6} {:>10} {:>10} {:>8}",
        "corruption", "side", "before", "after", "ratio"
    );
    for spec in ["gaussian-noise:0.2", "motion-blur@3", "motion-blur@5"] {
        for side in SIDES {
            let clean = scene(side);
            let mut frame = clean.clone();
            let mut engine = Engine::new(spec.parse().unwrap(), 1);
            let mut scratch = Scratch::default();
            let severity = Severity::new(spec.as_bytes()[spec.len() - 1] - b'0');
            let mut step = 0u64;
            let mut run_before = |frame: &mut Vec<u8>, step: u64| {
                frame.copy_from_slice(&clean);
                let mut image = Rgb8::new(side, side, frame).unwrap();
                let stream = DrawKey::new(1, 0, step, "cam").per_step(0);
                match severity {
                    Some(severity) if spec.starts_with("motion") => {
                        before::motion_blur(&mut image, severity, stream, &mut scratch)
                    }
                    _ => before::gaussian_noise(&mut image, 0.2, stream),
                }
            };
            let (mut old, mut new) = (Vec::new(), Vec::new());
            for round in 0..=rounds {
                let start = Instant::now();
                for _ in 0..frames {
                    step += 1;
                    run_before(&mut frame, step);
                    black_box(&frame);
                }
                let before = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
                let start = Instant::now();
                for _ in 0..frames {
                    step += 1;
                    frame.copy_from_slice(&clean);
                    let id = FrameId { episode: 0, step };
                    engine.apply("cam", id, side, side, &mut frame).unwrap();
                    black_box(&frame);
                }
                let after = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
                if round > 0 {
                    // Round 0 warms caches and builds the noise table.
                    old.push(before);
                    new.push(after);
                }
            }
            let (old, new) = (median(old), median(new));
            println!(
                "{spec:<20} {side:>6} {old:>10.3} {new:>10.3} {:>7.1}x",
                old / new
            );
        }
    }
}

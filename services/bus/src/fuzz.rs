//! A seeded mutation fuzzer for the decoding path, usable on the stable toolchain.
//!
//! `cargo fuzz` needs a nightly compiler, which this project's machines cannot fetch. This is
//! the equivalent the tests and `crt-fuzz-decode` run: start from well-formed frames and actions,
//! flip, insert, delete, splice and truncate bytes, and feed each result to
//! [`WireMessage::decode_checked`]. The property: decoding returns (`Ok` or a `Rejection`) and
//! never panics, and whatever it accepts satisfies the limits.

use prost::Message;

use crate::validate::{validate_image, Limits, WireMessage};
use crate::wire::{Action, Encoding, Frame, Hop, Image};

/// What a fuzzing run did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct FuzzReport {
    pub execs: u64,
    pub accepted: u64,
    pub rejected: std::collections::BTreeMap<&'static str, u64>,
}

/// SplitMix64: tiny, seeded, good enough to drive mutations reproducibly.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Well-formed messages the mutations start from.
fn seeds() -> Vec<Vec<u8>> {
    let image = |camera: &str, w: u32, h: u32| Image {
        camera: camera.into(),
        width: w,
        height: h,
        encoding: Encoding::Rgb8 as i32,
        data: (0..w * h * 3).map(|i| i as u8).collect(),
    };
    let hop = Hop {
        node: "sim".into(),
        recv_unix_ns: 1,
        send_unix_ns: 2,
    };
    vec![
        Frame {
            episode: 1,
            step: 2,
            images: vec![image("agentview", 6, 4), image("wrist", 3, 3)],
            state: vec![0.5; 9],
            instruction: "put the bowl on the plate".into(),
            hops: vec![hop.clone()],
            ..Frame::default()
        }
        .encode_to_vec(),
        Action {
            episode: 1,
            step: 2,
            action: vec![0.1, -0.2, 0.3, 1.0],
            hops: vec![hop],
        }
        .encode_to_vec(),
    ]
}

fn mutate(rng: &mut SplitMix, input: &mut Vec<u8>, corpus: &[Vec<u8>]) {
    for _ in 0..1 + rng.below(4) {
        match rng.below(6) {
            0 if !input.is_empty() => {
                let at = rng.below(input.len());
                input[at] ^= 1 << rng.below(8);
            }
            1 if !input.is_empty() => {
                let at = rng.below(input.len());
                input[at] = [0x00, 0xff, 0x7f, 0x80][rng.below(4)];
            }
            2 => {
                let at = rng.below(input.len() + 1);
                input.insert(at, rng.next() as u8);
            }
            3 if !input.is_empty() => {
                let at = rng.below(input.len());
                let len = rng.below(input.len() - at) + 1;
                input.drain(at..at + len);
            }
            4 => {
                let other = &corpus[rng.below(corpus.len())];
                let from = rng.below(other.len());
                let at = rng.below(input.len() + 1);
                let piece: Vec<u8> = other[from..]
                    .iter()
                    .take(1 + rng.below(16))
                    .copied()
                    .collect();
                input.splice(at..at, piece);
            }
            _ => {
                let keep = rng.below(input.len() + 1);
                input.truncate(keep);
            }
        }
    }
}

/// Runs `execs` mutated inputs through both decoders.
pub fn run(seed: u64, execs: u64, limits: &Limits) -> FuzzReport {
    let corpus = seeds();
    let mut rng = SplitMix(seed);
    let mut report = FuzzReport::default();
    for _ in 0..execs {
        let mut input = corpus[rng.below(corpus.len())].clone();
        mutate(&mut rng, &mut input, &corpus);
        report.execs += 1;
        match Frame::decode_checked(&input, limits) {
            Ok(frame) => {
                report.accepted += 1;
                // Whatever is accepted really satisfies the limits.
                assert!(!frame.images.is_empty() && frame.images.len() <= limits.max_images);
                for image in &frame.images {
                    assert!(validate_image(image, limits).is_ok());
                }
            }
            Err(rejection) => *report.rejected.entry(rejection.kind()).or_default() += 1,
        }
        if let Ok(action) = Action::decode_checked(&input, limits) {
            assert!(action.action.len() <= limits.max_vector_len);
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutated_payloads_never_panic_the_decoder() {
        let report = run(7, 20_000, &Limits::default());
        assert_eq!(report.execs, 20_000);
        // The mutations must reach deep enough to hit several refusals, and leave some inputs
        // valid, or the fuzzer is not exploring.
        assert!(report.rejected.len() >= 3, "{report:?}");
        assert!(report.rejected.contains_key("malformed"), "{report:?}");
        assert!(report.rejected.contains_key("size_mismatch"), "{report:?}");
        assert!(report.accepted > 0, "{report:?}");
    }

    #[test]
    fn the_same_seed_explores_the_same_inputs() {
        assert_eq!(
            run(3, 2_000, &Limits::default()),
            run(3, 2_000, &Limits::default())
        );
    }
}

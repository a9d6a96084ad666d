//! The statistics the issue pins: each corruption does exactly what its documentation says.

use crt_corruption::corruptions::{centered_square, horizontal_lines, water_drops};
use crt_corruption::{Engine, EngineError, Extended, FrameId, Spec};

const W: usize = 96;
const H: usize = 80;

/// A textured image (so blurs and drops have something to change) that is never pure black.
fn scene(width: usize, height: usize) -> Vec<u8> {
    let mut data = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            // Smooth gradients, a checkerboard and a little hashed texture: edges for the blurs,
            // and no channel ever 0 or 255.
            let texture = ((x * 2_654_435_761 + y * 40_503) >> 7) % 23;
            data.push((40 + (x * 150) / width + texture) as u8);
            data.push((40 + (y * 150) / height + texture) as u8);
            data.push((40 + ((x / 8 + y / 8) % 2) * 150 + texture) as u8);
        }
    }
    data
}

fn corrupt(spec: &str, seed: u64, episode: u64, step: u64, image: &[u8]) -> Vec<u8> {
    corrupt_sized(spec, seed, episode, step, image, W, H)
}

fn corrupt_sized(
    spec: &str,
    seed: u64,
    episode: u64,
    step: u64,
    image: &[u8],
    width: usize,
    height: usize,
) -> Vec<u8> {
    let mut out = image.to_vec();
    Engine::new(spec.parse().unwrap(), seed)
        .apply(
            "agentview",
            FrameId { episode, step },
            width,
            height,
            &mut out,
        )
        .unwrap();
    out
}

fn row_is_black(image: &[u8], width: usize, y: usize) -> bool {
    image[y * width * 3..(y + 1) * width * 3]
        .iter()
        .all(|&v| v == 0)
}

#[test]
fn horizontal_lines_cover_exactly_the_fraction_of_rows_asked() {
    let clean = scene(W, H);
    for (fraction, rows) in [(0.2, 16), (0.5, 40), (0.0, 0), (1.0, 80)] {
        assert_eq!(horizontal_lines::row_count(H, fraction), rows);
        for step in 0..5 {
            let out = corrupt(&format!("horizontal-lines:{fraction}"), 1, 0, step, &clean);
            let black: Vec<usize> = (0..H).filter(|&y| row_is_black(&out, W, y)).collect();
            assert_eq!(black.len(), rows, "fraction {fraction}, step {step}");
            // Every other row is untouched.
            for y in (0..H).filter(|y| !black.contains(y)) {
                let span = y * W * 3..(y + 1) * W * 3;
                assert_eq!(out[span.clone()], clean[span], "row {y} changed");
            }
        }
    }
}

#[test]
fn horizontal_lines_move_every_step() {
    let clean = scene(W, H);
    let rows_at = |step| -> Vec<usize> {
        let out = corrupt("horizontal-lines:0.2", 1, 0, step, &clean);
        (0..H).filter(|&y| row_is_black(&out, W, y)).collect()
    };
    assert_ne!(rows_at(0), rows_at(1));
}

#[test]
fn gaussian_noise_has_the_papers_std_on_mid_grey() {
    let (width, height) = (256, 256);
    let grey = vec![128u8; width * height * 3];
    let out = corrupt_sized("gaussian-noise:0.2", 3, 0, 0, &grey, width, height);
    let diffs: Vec<f64> = out
        .iter()
        .map(|&v| (f64::from(v) - 128.0) / 255.0)
        .collect();
    let n = diffs.len() as f64;
    let mean = diffs.iter().sum::<f64>() / n;
    let std = (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!((std - 0.20).abs() <= 0.01, "measured std {std}");
    assert!(mean.abs() < 0.005, "noise is not zero-mean: {mean}");
}

#[test]
fn the_centered_square_is_black_centred_and_of_the_documented_side() {
    let clean = scene(W, H);
    let out = corrupt("centered-square", 0, 0, 0, &clean);
    let (x0, y0, side) = centered_square::bounds(W, H, centered_square::DEFAULT_SIDE);
    assert_eq!(
        side,
        (0.3 * H as f64).round() as usize,
        "side is 0.3 of min(H, W)"
    );
    // Centred: the margins differ by at most one pixel.
    assert!((W - side - x0).abs_diff(x0) <= 1 && (H - side - y0).abs_diff(y0) <= 1);
    for y in 0..H {
        for x in 0..W {
            let at = (y * W + x) * 3;
            let inside = (x0..x0 + side).contains(&x) && (y0..y0 + side).contains(&y);
            if inside {
                assert_eq!(out[at..at + 3], [0, 0, 0], "({x}, {y}) inside");
            } else {
                assert_eq!(out[at..at + 3], clean[at..at + 3], "({x}, {y}) outside");
            }
        }
    }
    // The square does not move between steps, episodes or seeds.
    assert!(corrupt("centered-square", 9, 4, 17, &clean) == out);
}

#[test]
fn water_drops_change_a_bounded_share_of_pixels_and_stay_put_across_steps() {
    let clean = scene(W, H);
    let changed = |out: &[u8]| -> usize {
        out.chunks_exact(3)
            .zip(clean.chunks_exact(3))
            .filter(|(a, b)| a != b)
            .count()
    };
    let first = corrupt("water-drops", 5, 2, 0, &clean);
    let share = changed(&first) as f64 / (W * H) as f64;
    let bound = water_drops::max_changed_fraction(W, H, water_drops::DEFAULT_COUNT);
    assert!(share > 0.01, "drops changed only {share} of the pixels");
    assert!(share <= bound, "drops changed {share} > bound {bound}");
    for step in [1, 2, 50] {
        assert!(
            corrupt("water-drops", 5, 2, step, &clean) == first,
            "drops moved at step {step}"
        );
    }
    // A new episode puts them elsewhere.
    assert!(corrupt("water-drops", 5, 3, 0, &clean) != first);
}

#[test]
fn noise_changes_every_step_while_lens_artifacts_do_not() {
    let clean = scene(W, H);
    for lens in [
        "water-drops",
        "dead-pixels@3",
        "lens-dirt@3",
        "cracked-lens@3",
        "centered-square",
    ] {
        assert!(
            corrupt(lens, 1, 0, 3, &clean) == corrupt(lens, 1, 0, 4, &clean),
            "{lens} moved between steps"
        );
    }
    for signal in [
        "gaussian-noise:0.2",
        "salt-and-pepper@3",
        "vertical-lines@3",
        "scanline-dropout@3",
        "motion-blur@5",
    ] {
        assert!(
            corrupt(signal, 1, 0, 3, &clean) != corrupt(signal, 1, 0, 4, &clean),
            "{signal} did not change between steps"
        );
    }
    // Composed: the noise part changes, so the whole frame does.
    let spec = "water-drops,gaussian-noise:0.1";
    assert!(corrupt(spec, 1, 0, 3, &clean) != corrupt(spec, 1, 0, 4, &clean));
}

#[test]
fn the_same_inputs_give_identical_bytes_and_another_seed_differs() {
    let clean = scene(W, H);
    let every: Vec<String> = [
        "centered-square",
        "gaussian-noise:0.2",
        "horizontal-lines:0.5",
        "water-drops",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain(Extended::ALL.iter().map(|e| format!("{}@5", e.name())))
    .collect();
    for spec in &every {
        let a = corrupt(spec, 11, 1, 2, &clean);
        assert!(
            a == corrupt(spec, 11, 1, 2, &clean),
            "{spec} not deterministic"
        );
        let seeded = !matches!(
            spec.as_str(),
            // Deterministic by design: no draws at all.
            "centered-square" | "defocus-blur@5" | "jpeg@5" | "brightness@5" | "contrast@5"
                | "exposure@5"
                // Never freezes the first frame it sees.
                | "frame-freeze@5"
        );
        if seeded {
            // Eight other seeds: all nine outputs must differ.
            let mut outputs: Vec<Vec<u8>> = (12..20)
                .map(|seed| corrupt(spec, seed, 1, 2, &clean))
                .chain(std::iter::once(a))
                .collect();
            outputs.sort();
            outputs.dedup();
            assert_eq!(outputs.len(), 9, "{spec}: seeds collide");
        }
    }
}

#[test]
fn every_corruption_changes_the_image_at_every_severity() {
    let clean = scene(W, H);
    for extended in Extended::ALL {
        if extended == Extended::FrameFreeze {
            continue; // Needs a sequence; see frame_freeze_repeats_the_held_frame.
        }
        for level in 1..=5 {
            let spec = format!("{}@{level}", extended.name());
            assert!(
                corrupt(&spec, 1, 0, 0, &clean) != clean,
                "{spec} changed nothing"
            );
        }
    }
}

#[test]
fn severities_are_ordered_for_the_measurable_ones() {
    let clean = scene(W, H);
    let changed = |spec: &str| -> usize {
        corrupt(spec, 1, 0, 0, &clean)
            .chunks_exact(3)
            .zip(clean.chunks_exact(3))
            .filter(|(a, b)| a != b)
            .count()
    };
    for name in [
        "dead-pixels",
        "salt-and-pepper",
        "vertical-lines",
        "scanline-dropout",
    ] {
        let counts: Vec<usize> = (1..=5).map(|s| changed(&format!("{name}@{s}"))).collect();
        assert!(
            counts.windows(2).all(|w| w[0] <= w[1]) && counts[0] < counts[4],
            "{name}: {counts:?}"
        );
    }
}

#[test]
fn cameras_get_independent_draws() {
    let clean = scene(W, H);
    let mut engine = Engine::new("water-drops".parse().unwrap(), 1);
    let mut apply = |camera: &str| {
        let mut out = clean.clone();
        engine
            .apply(camera, FrameId::default(), W, H, &mut out)
            .unwrap();
        out
    };
    let (a, b) = (apply("agentview"), apply("wrist"));
    assert!(a != b);
}

#[test]
fn frame_freeze_repeats_the_held_frame_within_an_episode_only() {
    // Each step's clean frame is distinct, so a repeat is recognisable.
    let frames: Vec<Vec<u8>> = (0..40u8).map(|i| vec![i; W * H * 3]).collect();
    let mut engine = Engine::new("frame-freeze@5".parse().unwrap(), 7);
    let mut outputs = Vec::new();
    for (step, frame) in frames.iter().enumerate() {
        let mut out = frame.clone();
        let id = FrameId {
            episode: 0,
            step: step as u64,
        };
        engine.apply("agentview", id, W, H, &mut out).unwrap();
        outputs.push(out);
    }
    assert!(
        outputs[0] == frames[0],
        "the first frame of an episode never freezes"
    );
    let frozen = (1..frames.len())
        .filter(|&i| outputs[i] != frames[i])
        .collect::<Vec<_>>();
    // Probability 0.5 per step over 39 steps: some but not all freeze.
    assert!(!frozen.is_empty() && frozen.len() < 39, "{frozen:?}");
    for &i in &frozen {
        assert!(
            outputs[i] == outputs[i - 1],
            "step {i} is not the previous output"
        );
    }
    // A new episode starts clean, whatever was held.
    let mut out = vec![200; W * H * 3];
    let id = FrameId {
        episode: 1,
        step: 0,
    };
    engine.apply("agentview", id, W, H, &mut out).unwrap();
    assert!(
        out.iter().all(|&v| v == 200),
        "a new episode replayed a held frame"
    );
}

#[test]
fn none_leaves_the_image_untouched() {
    let clean = scene(W, H);
    assert!(corrupt("none", 1, 2, 3, &clean) == clean);
}

#[test]
fn a_buffer_that_does_not_match_its_geometry_is_an_error_not_a_panic() {
    let mut engine = Engine::new(Spec::default(), 0);
    let mut short = vec![0; 10];
    for (width, height) in [(4, 4), (0, 0), (usize::MAX, 2), (1 << 20, 1 << 20)] {
        let err = engine
            .apply("cam", FrameId::default(), width, height, &mut short)
            .unwrap_err();
        assert!(matches!(err, EngineError::Geometry(_)), "{err}");
    }
}

#[test]
fn corruptions_work_on_one_pixel_and_on_thin_images() {
    for (width, height) in [(1, 1), (1, 7), (9, 1), (2, 3)] {
        let clean = scene(width, height);
        for spec in [
            "centered-square:1",
            "gaussian-noise:0.2",
            "horizontal-lines:0.5",
            "water-drops:64",
        ]
        .into_iter()
        .map(String::from)
        .chain(Extended::ALL.iter().map(|e| format!("{}@5", e.name())))
        {
            corrupt_sized(&spec, 1, 0, 0, &clean, width, height);
        }
    }
}

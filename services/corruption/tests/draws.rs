//! Which corruptions are drawn per episode, per step or never, pinned for every one of them.
//!
//! Each corruption module declares its `DRAWS`; this test states the classification a second
//! time, by hand, and checks both the declaration and the behaviour against it: a per-episode
//! corruption gives identical bytes on two steps of one episode and other bytes in another
//! episode or on another camera, a per-step one gives other bytes on the next step, and one
//! that never draws gives the same bytes whatever the seed, episode, step or camera.

use crt_corruption::rng::Draws::{self, Never, PerEpisode, PerStep};
use crt_corruption::{Corruption, Engine, Extended, FrameId, Paper, Spec};

const W: usize = 64;
const H: usize = 48;

/// Every corruption, as a spec, with how it must draw.
const CLASSES: [(&str, Draws); 17] = [
    ("centered-square", Never),
    ("gaussian-noise:0.2", PerStep),
    ("horizontal-lines:0.2", PerStep),
    ("water-drops", PerEpisode),
    ("dead-pixels@3", PerEpisode),
    ("salt-and-pepper@3", PerStep),
    ("motion-blur@3", PerStep),
    ("defocus-blur@3", Never),
    ("jpeg@3", Never),
    ("brightness@3", Never),
    ("contrast@3", Never),
    ("exposure@3", Never),
    ("vertical-lines@3", PerStep),
    ("scanline-dropout@3", PerStep),
    ("lens-dirt@3", PerEpisode),
    ("cracked-lens@3", PerEpisode),
    ("frame-freeze@5", PerStep),
];

/// A gradient in red and green, and a quadratic one in blue (so a blur's direction shows),
/// never 0 or 255.
fn gradient() -> Vec<u8> {
    let mut data = Vec::with_capacity(W * H * 3);
    for y in 0..H {
        for x in 0..W {
            data.push((20 + x * 200 / W) as u8);
            data.push((20 + y * 200 / H) as u8);
            data.push((20 + (x * x + 3 * y * y) % 200) as u8);
        }
    }
    data
}

fn item(spec: &str) -> Corruption {
    let spec: Spec = spec.parse().unwrap();
    assert_eq!(spec.items().len(), 1);
    spec.items()[0]
}

/// One frame through a fresh engine.
fn corrupt(spec: &str, seed: u64, camera: &str, episode: u64, step: u64) -> Vec<u8> {
    let mut out = gradient();
    Engine::new(spec.parse().unwrap(), seed)
        .apply(camera, FrameId { episode, step }, W, H, &mut out)
        .unwrap();
    out
}

#[test]
fn the_table_names_every_corruption_once() {
    let mut names: Vec<&str> = CLASSES.iter().map(|(spec, _)| item(spec).name()).collect();
    names.sort_unstable();
    let mut every: Vec<&str> = Paper::ALL
        .iter()
        .map(Paper::name)
        .chain(Extended::ALL.iter().map(Extended::name))
        .collect();
    every.sort_unstable();
    assert_eq!(names, every);
}

#[test]
fn every_corruption_declares_the_pinned_kind_of_draws() {
    for (spec, draws) in CLASSES {
        assert_eq!(item(spec).draws(), draws, "{spec}");
    }
}

#[test]
fn every_corruption_behaves_as_it_declares() {
    for (spec, draws) in CLASSES {
        if item(spec).name() == "frame-freeze" {
            continue; // Needs a sequence: see the next test.
        }
        let frame = corrupt(spec, 1, "agentview", 0, 3);
        assert!(frame != gradient(), "{spec} changed nothing");
        let next_step = corrupt(spec, 1, "agentview", 0, 4);
        let next_episode = corrupt(spec, 1, "agentview", 1, 3);
        let other_camera = corrupt(spec, 1, "wrist", 0, 3);
        match draws {
            PerEpisode => {
                assert!(frame == next_step, "{spec} moved between steps");
                assert!(frame != next_episode, "{spec} is the same in a new episode");
                assert!(
                    frame != other_camera,
                    "{spec} is the same on another camera"
                );
            }
            PerStep => {
                assert!(frame != next_step, "{spec} did not change between steps");
                assert!(
                    frame != other_camera,
                    "{spec} is the same on another camera"
                );
            }
            Never => {
                let elsewhere = corrupt(spec, 99, "wrist", 7, 40);
                assert!(frame == elsewhere, "{spec} depends on the key");
            }
        }
    }
}

#[test]
fn frame_freeze_decides_afresh_at_every_step() {
    // Per step: over one episode some steps freeze and some do not. Drawn per episode (or
    // never), every step after the first would decide the same way.
    let mut engine = Engine::new("frame-freeze@5".parse().unwrap(), 7);
    let mut frozen = Vec::new();
    for step in 0..40u8 {
        let clean = vec![step; W * H * 3];
        let mut out = clean.clone();
        let id = FrameId {
            episode: 0,
            step: u64::from(step),
        };
        engine.apply("agentview", id, W, H, &mut out).unwrap();
        frozen.push(out != clean);
    }
    assert!(!frozen[0], "the first frame of an episode never freezes");
    let count = frozen.iter().filter(|&&f| f).count();
    assert!(count > 0 && count < 39, "{frozen:?}");
}

#[test]
fn the_list_line_says_what_draws_says() {
    // `--list` states the kind of draws in words; keep the words and the constant together.
    for (spec, draws) in CLASSES {
        let line = match item(spec) {
            Corruption::Paper(paper) => paper.describe(),
            Corruption::Extended(extended, _) => extended.describe(),
        };
        let (episode, step) = (line.contains("episode"), line.contains("step"));
        let agrees = match draws {
            PerEpisode => episode && !step,
            PerStep => step,
            Never => !episode && !step,
        };
        assert!(agrees, "{spec} is {draws:?} but --list says: {line}");
    }
}

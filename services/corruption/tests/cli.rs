//! crt-corrupt end to end: real files, the real binary.

mod common;

use std::path::Path;

use common::{assert_success, crt_corrupt, path, scratch_dir};
use crt_corruption::{Engine, FrameId};
use image::RgbImage;

fn frame(seed: u8) -> RgbImage {
    RgbImage::from_fn(40, 30, |x, y| {
        image::Rgb([(x * 5) as u8 + seed, (y * 7) as u8, 100 + seed])
    })
}

#[test]
fn one_file_matches_the_library_for_the_same_key() {
    let dir = scratch_dir("file");
    let (input, output) = (dir.join("in.png"), dir.join("out.png"));
    frame(0).save(&input).unwrap();
    let run = crt_corrupt(&[
        "--corruption",
        "gaussian-noise:0.2,water-drops",
        "--seed",
        "9",
        "--episode",
        "2",
        "--step",
        "5",
        path(&input),
        path(&output),
    ]);
    assert_success(&run);

    let mut expected = frame(0);
    Engine::new("gaussian-noise:0.2,water-drops".parse().unwrap(), 9)
        .apply(
            "camera",
            FrameId {
                episode: 2,
                step: 5,
            },
            40,
            30,
            expected.as_mut(),
        )
        .unwrap();
    let written = image::open(&output).unwrap().into_rgb8();
    assert!(written == expected, "the CLI and the library disagree");
}

#[test]
fn directory_mode_writes_variants_and_a_manifest_of_pairs() {
    let dir = scratch_dir("dir");
    let (input, output) = (dir.join("clean"), dir.join("corrupted"));
    std::fs::create_dir_all(&input).unwrap();
    for i in 0..3u8 {
        frame(i).save(input.join(format!("{i:04}.png"))).unwrap();
    }
    std::fs::write(input.join("notes.txt"), "not a frame").unwrap();
    let run = crt_corrupt(&[
        "-c",
        "horizontal-lines:0.5",
        "--seed",
        "4",
        "--variants",
        "2",
        path(&input),
        path(&output),
    ]);
    assert_success(&run);

    let manifest = std::fs::read_to_string(output.join("manifest.jsonl")).unwrap();
    let pairs: Vec<serde_json::Value> = manifest
        .lines()
        .map(|line| serde_json::from_str(line).unwrap())
        .collect();
    assert_eq!(pairs.len(), 6, "3 frames x 2 variants");
    for pair in &pairs {
        let corrupted = output.join(pair["corrupted"].as_str().unwrap());
        let image = image::open(&corrupted).unwrap().into_rgb8();
        // Half the rows black: the spec was applied.
        let black = (0..30)
            .filter(|&y| (0..40).all(|x| image.get_pixel(x, y).0 == [0, 0, 0]))
            .count();
        assert_eq!(black, 15, "{corrupted:?}");
        assert_eq!(pair["spec"], "horizontal-lines:0.5");
        let variant = pair["variant"].as_u64().unwrap();
        assert_eq!(pair["seed"].as_u64().unwrap(), 4 + variant);
        assert!(Path::new(pair["clean"].as_str().unwrap()).is_file());
    }
    let steps: Vec<u64> = pairs.iter().map(|p| p["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [0, 1, 2, 0, 1, 2]);
}

#[test]
fn a_bad_spec_fails_with_the_valid_names() {
    let run = crt_corrupt(&["-c", "fog@2", "a.png", "b.png"]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("unknown corruption \"fog\""), "{stderr}");
    assert!(
        stderr.contains("water-drops") && stderr.contains("frame-freeze"),
        "{stderr}"
    );
}

#[test]
fn list_names_every_corruption_with_its_defaults() {
    let run = crt_corrupt(&["--list"]);
    assert!(run.status.success());
    let stdout = String::from_utf8_lossy(&run.stdout);
    for needle in [
        "centered-square[:SIDE]",
        "default 0.3",
        "default 0.2 (the paper's)",
        "water-drops[:COUNT]",
        "default 8",
        "radius 0.04-0.1",
        "frame-freeze@SEVERITY",
    ] {
        assert!(
            stdout.contains(needle),
            "--list lacks {needle:?}:\n{stdout}"
        );
    }
    let specs = crt_corrupt(&["--list-specs"]);
    let specs = String::from_utf8_lossy(&specs.stdout);
    assert_eq!(specs.lines().count(), 5 + 13 * 5);
    assert!(specs
        .lines()
        .all(|s| s.parse::<crt_corruption::Spec>().is_ok()));
}

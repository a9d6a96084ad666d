//! `crt-corrupt --pairs` end to end: a tiny clean set on disk, the real binary, the paired set
//! it writes checked against the format (`src/bin/crt-corrupt/pairs.rs`) and the engine.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use common::{assert_success, crt_corrupt, path, scratch_dir};
use crt_corruption::{Engine, FrameId};
use image::RgbImage;
use serde_json::{json, Value};

const W: u32 = 32;
const H: u32 = 24;
/// Two tasks of one episode each, listed in the index in the reverse of bus order.
const TASKS: [(&str, u64); 2] = [("metaworld/reach-v3", 4), ("metaworld/drawer-close-v3", 7)];
/// Every third step kept, as `crt-dataset --every 3` does.
const STEPS: [u64; 3] = [0, 3, 6];
/// Index order of the cameras of a step (not alphabetical, so a sort by camera would show).
const CAMERAS: [&str; 2] = ["wrist", "corner"];

/// One frame of the set, as the index names it.
#[derive(Debug, Clone)]
struct Frame {
    task: &'static str,
    episode: u64,
    step: u64,
    camera: &'static str,
    path: String,
}

fn frame_path(task: &str, episode: u64, camera: &str, step: u64) -> String {
    format!("{task}/ep{episode:06}/{camera}/{step:06}.png")
}

/// The frames in the order the index lists them: tasks as above, steps backwards.
fn index_order() -> Vec<Frame> {
    let mut frames = Vec::new();
    for (task, episode) in TASKS {
        for step in STEPS.into_iter().rev() {
            for camera in CAMERAS {
                let path = frame_path(task, episode, camera, step);
                frames.push(Frame {
                    task,
                    episode,
                    step,
                    camera,
                    path,
                });
            }
        }
    }
    frames
}

/// Bus order: by (task, episode, step), cameras in index order.
fn bus_order() -> Vec<Frame> {
    let mut frames = index_order();
    frames.sort_by_key(|f| (f.task, f.episode, f.step));
    frames
}

/// A distinct gradient per frame, never 0 or 255 in any channel.
fn clean_image(frame: &Frame) -> RgbImage {
    let camera = CAMERAS.iter().position(|&c| c == frame.camera).unwrap() as u32;
    let (episode, step) = (frame.episode as u32, frame.step as u32);
    RgbImage::from_fn(W, H, |x, y| {
        image::Rgb([
            (20 + x * 6 + step) as u8,
            (20 + y * 7 + episode * 3) as u8,
            (60 + camera * 50 + (x + y) % 10) as u8,
        ])
    })
}

/// The index lines of the set, one JSON object each, with keys the reader must ignore.
fn index_lines() -> Vec<String> {
    index_order()
        .iter()
        .map(|f| {
            json!({
                "task": f.task, "episode": f.episode, "step": f.step, "camera": f.camera,
                "path": f.path, "width": W, "height": H, "seed": 11, "note": "ignored",
            })
            .to_string()
        })
        .collect()
}

fn write_index(set: &Path, lines: &[String]) {
    std::fs::write(set.join("index.jsonl"), lines.join("\n") + "\n").unwrap();
}

/// A clean set in `dir/clean-set`: 2 episodes x 3 steps x 2 cameras.
fn clean_set(dir: &Path) -> PathBuf {
    let set = dir.join("clean-set");
    for frame in index_order() {
        let file = set.join(&frame.path);
        std::fs::create_dir_all(file.parent().unwrap()).unwrap();
        clean_image(&frame).save(&file).unwrap();
    }
    write_index(&set, &index_lines());
    std::fs::write(
        set.join("meta.json"),
        r#"{"benchmark": "metaworld", "width": 32}"#,
    )
    .unwrap();
    set
}

fn pairs(set: &Path, out: &Path, spec: &str, seed: u64) -> Output {
    let seed = seed.to_string();
    crt_corrupt(&["--pairs", "-c", spec, "--seed", &seed, path(set), path(out)])
}

fn load(path: &Path) -> RgbImage {
    image::open(path).unwrap().into_rgb8()
}

fn corrupted(out: &Path, frame: &Frame) -> RgbImage {
    load(&out.join("corrupted").join(&frame.path))
}

#[test]
fn the_manifest_lists_every_image_in_bus_order_with_exactly_the_format_keys() {
    let dir = scratch_dir("manifest");
    let (set, out) = (clean_set(&dir), dir.join("paired"));
    let run = pairs(&set, &out, "water-drops", 3);
    assert_success(&run);

    let expected: Vec<String> = bus_order()
        .iter()
        .map(|f| {
            format!(
                r#"{{"task":"{}","episode":{},"step":{},"camera":"{}","clean":"clean/{}","corrupted":"corrupted/{}","spec":"water-drops:8","seed":3}}"#,
                f.task, f.episode, f.step, f.camera, f.path, f.path
            )
        })
        .collect();
    let manifest = std::fs::read_to_string(out.join("pairs.jsonl")).unwrap();
    assert_eq!(manifest.lines().collect::<Vec<_>>(), expected);
    assert_eq!(expected.len(), 2 * 3 * 2);

    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta.json")).unwrap()).unwrap();
    assert_eq!(
        meta,
        json!({
            "format": "crt-pairs/1",
            "clean_set": path(&set),
            "benchmark": "metaworld",
            "spec": "water-drops:8",
            "seed": 3,
            "pairs": 12,
            "writer": format!("crt-corrupt {}", env!("CARGO_PKG_VERSION")),
        })
    );

    for frame in bus_order() {
        let clean = std::fs::read(out.join("clean").join(&frame.path)).unwrap();
        assert!(clean == std::fs::read(set.join(&frame.path)).unwrap());
        let image = corrupted(&out, &frame);
        assert_eq!(image.dimensions(), (W, H));
        assert!(image != clean_image(&frame), "{} not corrupted", frame.path);
    }
    assert!(!out.join("pairs.jsonl.partial").exists());
    // The clean set's own description travels along: a paired set stands alone.
    for name in ["index.jsonl", "meta.json"] {
        let copied = std::fs::read(out.join("clean").join(name)).unwrap();
        assert!(copied == std::fs::read(set.join(name)).unwrap(), "{name}");
    }
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("wrote 12 pairs"), "{stderr}");
}

#[test]
fn a_second_run_replays_the_same_bytes() {
    let dir = scratch_dir("replay");
    let set = clean_set(&dir);
    let (a, b) = (dir.join("a"), dir.join("b"));
    let spec = "water-drops,gaussian-noise:0.2,frame-freeze@3";
    assert_success(&pairs(&set, &a, spec, 5));
    assert_success(&pairs(&set, &b, spec, 5));
    for frame in bus_order() {
        let file = |out: &Path| std::fs::read(out.join("corrupted").join(&frame.path)).unwrap();
        assert!(file(&a) == file(&b), "{} differs between runs", frame.path);
    }
    let manifest = |out: &Path| std::fs::read(out.join("pairs.jsonl")).unwrap();
    assert_eq!(manifest(&a), manifest(&b));
}

/// The pixels with a channel at 0 or 255: exactly the dead and stuck ones, as no clean pixel
/// has such a channel.
fn defect_mask(image: &RgbImage) -> Vec<usize> {
    image
        .pixels()
        .enumerate()
        .filter(|(_, p)| p.0.iter().any(|&v| v == 0 || v == 255))
        .map(|(i, _)| i)
        .collect()
}

#[test]
fn per_episode_defects_stay_put_within_an_episode_and_per_step_noise_does_not() {
    let dir = scratch_dir("draws");
    let set = clean_set(&dir);
    let (lens, noise) = (dir.join("dead-pixels"), dir.join("noise"));
    assert_success(&pairs(&set, &lens, "dead-pixels@5", 2));
    assert_success(&pairs(&set, &noise, "gaussian-noise:0.2", 2));

    let mut masks: HashMap<(u64, &str), Vec<usize>> = HashMap::new();
    for frame in bus_order() {
        let mask = defect_mask(&corrupted(&lens, &frame));
        assert!(!mask.is_empty());
        let first = masks
            .entry((frame.episode, frame.camera))
            .or_insert(mask.clone());
        assert_eq!(*first, mask, "dead pixels moved at {}", frame.path);
    }
    let [(_, e1), (_, e2)] = TASKS;
    assert_ne!(
        masks[&(e1, "wrist")],
        masks[&(e2, "wrist")],
        "same in two episodes"
    );
    assert_ne!(
        masks[&(e1, "wrist")],
        masks[&(e1, "corner")],
        "same on two cameras"
    );

    let residual = |frame: &Frame| -> Vec<i16> {
        let clean = clean_image(frame);
        corrupted(&noise, frame)
            .as_raw()
            .iter()
            .zip(clean.as_raw())
            .map(|(&c, &v)| i16::from(c) - i16::from(v))
            .collect()
    };
    let frames = bus_order();
    let residuals: Vec<Vec<i16>> = frames.iter().map(residual).collect();
    for (i, a) in frames.iter().enumerate() {
        for (j, b) in frames.iter().enumerate().skip(i + 1) {
            assert!(
                residuals[i] != residuals[j],
                "{} and {} got the same noise",
                a.path,
                b.path
            );
        }
    }
}

#[test]
fn each_pair_is_what_single_file_mode_makes_for_its_frame() {
    let dir = scratch_dir("single");
    let (set, out) = (clean_set(&dir), dir.join("paired"));
    let spec = "water-drops,gaussian-noise:0.2,dead-pixels@2";
    assert_success(&pairs(&set, &out, spec, 9));
    for frame in bus_order() {
        let single = dir.join("single.png");
        let (episode, step) = (frame.episode.to_string(), frame.step.to_string());
        assert_success(&crt_corrupt(&[
            "-c",
            spec,
            "--seed",
            "9",
            "--episode",
            &episode,
            "--step",
            &step,
            "--camera",
            frame.camera,
            path(&set.join(&frame.path)),
            path(&single),
        ]));
        assert!(
            load(&single) == corrupted(&out, &frame),
            "{}: pairs mode and single-file mode disagree",
            frame.path
        );
    }
}

#[test]
fn frame_freeze_sees_the_frames_before_it_in_bus_order() {
    let dir = scratch_dir("freeze");
    let (set, out) = (clean_set(&dir), dir.join("paired"));
    assert_success(&pairs(&set, &out, "frame-freeze@5", 1));
    // What corrupt-node does with these frames arriving on the bus in order.
    let mut engine = Engine::new("frame-freeze@5".parse().unwrap(), 1);
    let mut frozen = 0;
    for frame in bus_order() {
        let mut expected = clean_image(&frame);
        let id = FrameId {
            episode: frame.episode,
            step: frame.step,
        };
        engine
            .apply(frame.camera, id, W as usize, H as usize, &mut expected)
            .unwrap();
        frozen += usize::from(expected != clean_image(&frame));
        assert!(corrupted(&out, &frame) == expected, "{}", frame.path);
    }
    assert!(frozen > 0, "seed 1 froze nothing: the test shows nothing");
}

#[test]
fn per_frame_flags_are_refused_in_pairs_mode() {
    for flag in [
        ["--episode", "2"],
        ["--step", "1"],
        ["--camera", "x"],
        ["--variants", "2"],
    ] {
        let run = crt_corrupt(&["--pairs", "-c", "jpeg@1", flag[0], flag[1], "a", "b"]);
        assert_eq!(run.status.code(), Some(2), "{flag:?}");
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(stderr.contains("cannot be used with"), "{stderr}");
    }
}

/// Runs pairs mode on a clean set altered by `tamper`; it must fail cleanly, write no
/// manifest, and its message must contain every one of `needles`.
fn refused(name: &str, tamper: impl FnOnce(&Path, &mut Vec<String>), needles: &[&str]) {
    let dir = scratch_dir(name);
    let (set, out) = (clean_set(&dir), dir.join("paired"));
    let mut lines = index_lines();
    tamper(&set, &mut lines);
    if set.join("index.jsonl").exists() {
        write_index(&set, &lines);
    }
    let run = pairs(&set, &out, "water-drops", 0);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{name}: {stderr}");
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "{name}: no {needle:?} in {stderr}");
    }
    assert!(
        !out.join("pairs.jsonl").exists(),
        "{name}: wrote a manifest"
    );
}

fn edit_line(
    lines: &mut [String],
    line: usize,
    edit: impl FnOnce(&mut serde_json::Map<String, Value>),
) {
    let mut value: Value = serde_json::from_str(&lines[line - 1]).unwrap();
    edit(value.as_object_mut().unwrap());
    lines[line - 1] = value.to_string();
}

#[test]
fn a_missing_index_is_refused() {
    refused(
        "no-index",
        |set, _| std::fs::remove_file(set.join("index.jsonl")).unwrap(),
        &[
            "index.jsonl",
            "cannot read",
            "a clean set is a folder with index.jsonl",
        ],
    );
}

#[test]
fn a_malformed_line_is_refused_with_its_number() {
    refused(
        "malformed",
        |_, lines| lines[2] = "{\"task\": \"metaworld/reach-v3\", ".into(),
        &["index.jsonl:3:", "each line must be one JSON object"],
    );
}

#[test]
fn a_missing_key_is_refused_with_its_name() {
    refused(
        "missing-key",
        |_, lines| {
            edit_line(lines, 2, |line| {
                line.remove("camera");
            })
        },
        &["index.jsonl:2:", "missing field `camera`"],
    );
}

#[test]
fn paths_that_escape_the_set_are_refused() {
    refused(
        "absolute",
        |_, lines| edit_line(lines, 1, |line| line["path"] = json!("/etc/frame.png")),
        &["index.jsonl:1:", "is absolute"],
    );
    refused(
        "parent",
        |_, lines| {
            edit_line(lines, 4, |line| {
                line["path"] = json!("../outside/frame.png")
            })
        },
        &["index.jsonl:4:", "leaves the clean set"],
    );
}

#[test]
fn an_image_of_another_size_than_its_line_is_refused() {
    refused(
        "size",
        |_, lines| edit_line(lines, 5, |line| line["width"] = json!(33)),
        &["index.jsonl:5", "is 32x24 but its index line says 33x24"],
    );
}

#[test]
fn frames_that_would_share_draws_are_refused() {
    refused(
        "same-path",
        |_, lines| {
            let first: Value = serde_json::from_str(&lines[0]).unwrap();
            edit_line(lines, 3, |line| line["path"] = first["path"].clone())
        },
        &["index.jsonl:3:", "already listed on line 1"],
    );
    refused(
        "same-frame",
        |_, lines| edit_line(lines, 2, |line| line["camera"] = json!("wrist")),
        &[
            "index.jsonl:2:",
            "camera \"wrist\" is already listed on line 1",
        ],
    );
    refused(
        "episode-in-two-tasks",
        |_, lines| {
            edit_line(lines, 7, |line| {
                line["episode"] = json!(4);
                line["step"] = json!(9); // Not also a frame of line 1.
            })
        },
        &[
            "index.jsonl:7:",
            "episode 4 is under task",
            "unique across the set",
        ],
    );
}

#[test]
fn an_existing_paired_set_is_never_overwritten() {
    let dir = scratch_dir("exists");
    let (set, out) = (clean_set(&dir), dir.join("paired"));
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("pairs.jsonl"), "keep me\n").unwrap();
    let run = pairs(&set, &out, "water-drops", 0);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("pairs.jsonl already exists"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(out.join("pairs.jsonl")).unwrap(),
        "keep me\n"
    );
    assert!(!out.join("corrupted").exists());
}

#[test]
fn an_unfinished_run_is_replaced_and_the_clean_set_is_left_alone() {
    let dir = scratch_dir("unfinished");
    let (set, out) = (clean_set(&dir), dir.join("paired"));
    assert_success(&pairs(&set, &out, "water-drops", 0));
    // As if the run had died before its last step: no manifest, its files still there.
    std::fs::remove_file(out.join("pairs.jsonl")).unwrap();
    assert_success(&pairs(&set, &out, "centered-square", 0));
    for frame in bus_order() {
        assert!(
            load(&set.join(&frame.path)) == clean_image(&frame),
            "clean image changed"
        );
        assert!(load(&out.join("clean").join(&frame.path)) == clean_image(&frame));
    }
    // The clean set inside OUT would make OUT/clean/<path> the clean image itself.
    let run = pairs(&set, &dir, "water-drops", 0);
    assert_eq!(run.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&run.stderr).contains("is inside OUT"));
}

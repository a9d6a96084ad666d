//! ns per frame per corruption at the pipeline's sizes (224², LIBERO's 360², Meta-World's 480²),
//! and each as a ratio to a plain memcpy of the same frame.
//!
//! `cargo bench -p crt-corruption` (add a filter such as `-- 360` to run one size). Criterion
//! measures; after it finishes, the ratio table is computed from its own estimates in
//! `target/criterion/*/new/estimates.json`, so both views come from the same runs.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{BatchSize, Criterion};
use crt_corruption::{Engine, Extended, FrameId};

const SIDES: [usize; 3] = [224, 360, 480];

/// The paper's five at its parameters and the extended set at the middle severity.
fn specs() -> Vec<String> {
    let mut specs: Vec<String> = [
        "centered-square",
        "gaussian-noise:0.2",
        "horizontal-lines:0.2",
        "horizontal-lines:0.5",
        "water-drops",
    ]
    .map(String::from)
    .to_vec();
    specs.extend(Extended::ALL.iter().map(|e| format!("{}@3", e.name())));
    specs
}

fn scene(side: usize) -> Vec<u8> {
    (0..side * side * 3)
        .map(|i| ((i * 31 + i / (side * 3) * 17) % 251) as u8)
        .collect()
}

fn bench(c: &mut Criterion) {
    for side in SIDES {
        let clean = scene(side);
        let mut group = c.benchmark_group(format!("{side}"));
        group.sample_size(20);
        let mut copy = vec![0u8; clean.len()];
        group.bench_function("memcpy", |b| {
            b.iter(|| copy.copy_from_slice(black_box(&clean)))
        });
        for spec in specs() {
            let mut engine = Engine::new(spec.parse().unwrap(), 1);
            let mut step = 0;
            group.bench_function(spec.as_str(), |b| {
                b.iter_batched_ref(
                    || clean.clone(),
                    |frame| {
                        step += 1;
                        let id = FrameId { episode: 0, step };
                        engine.apply("cam", id, side, side, frame).unwrap();
                    },
                    BatchSize::LargeInput,
                )
            });
        }
        group.finish();
    }
}

/// Criterion's median estimate (ns) of `group/id`, if that benchmark ran: on a loaded machine
/// the median resists the slow outliers that pull the mean.
fn median_ns(root: &std::path::Path, group: &str, id: &str) -> Option<f64> {
    // Criterion turns characters it deems unsafe in file names (':' and ',') into '_'.
    let dir: String = id
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || "-.@".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    let path = root.join(group).join(dir).join("new/estimates.json");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    json["median"]["point_estimate"].as_f64()
}

fn ratio_table() {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target"));
    let root = target.join("criterion");
    println!("\nns per frame (criterion's median), and ratio to memcpy of the same frame:");
    println!(
        "{:<24} {:>22} {:>22} {:>22}",
        "corruption", "224²", "360²", "480²"
    );
    for spec in specs() {
        let cells: Vec<String> = SIDES
            .iter()
            .map(|side| {
                let group = side.to_string();
                match (
                    median_ns(&root, &group, &spec),
                    median_ns(&root, &group, "memcpy"),
                ) {
                    (Some(ns), Some(copy)) => format!("{ns:>12.0} ({:>6.1}x)", ns / copy),
                    _ => "-".into(),
                }
            })
            .collect();
        println!(
            "{spec:<24} {:>22} {:>22} {:>22}",
            cells[0], cells[1], cells[2]
        );
    }
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    bench(&mut criterion);
    criterion.final_summary();
    ratio_table();
}

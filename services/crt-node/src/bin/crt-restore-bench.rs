//! `crt-restore-bench`: times the bare ONNX Runtime `run` against crt-node's whole restore step
//! (u8 → f32 conversion, resize when needed, batching, run, back to u8) on the same frame, in one
//! process, and prints one JSON object. `bench/crt_node.py` adds the bus hop and PyTorch eager.
//!
//! `crt-restore-bench --model models/metaworld.onnx --width 224 --height 224 --cameras 1`

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Parser;
use crt_bus::wire::{Encoding, Frame, Image};
use crt_node::model::{LoadOptions, Provider, RestorationModel};
use crt_node::pixels::rgb8_to_chw;
use crt_node::restorer::{Gate, Restorer};
use crt_node::runtime;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    model: PathBuf,
    #[arg(long, default_value_t = 224)]
    width: u32,
    #[arg(long, default_value_t = 224)]
    height: u32,
    #[arg(long, default_value_t = 1)]
    cameras: usize,
    #[arg(long, default_value_t = 30)]
    iters: usize,
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[arg(long)]
    ort_lib: Option<PathBuf>,
}

fn main() -> Result<()> {
    crt_bus::logging::init();
    let args = Args::parse();
    let environment = runtime::environment(&runtime::locate(args.ort_lib.as_deref())?)?;
    let options = LoadOptions {
        threads: args.threads,
        provider: Provider::Cpu,
    };
    let mut bare = RestorationModel::load(environment, &args.model, &options)?;
    let mut restorer = Restorer::new(
        RestorationModel::load(environment, &args.model, &options)?,
        None,
        Gate::Always,
    )?;

    let frame = test_frame(args.width, args.height, args.cameras);
    let (h, w) = bare
        .input_size
        .run_size(args.height as usize, args.width as usize);
    // The bare run gets an input already at the model's size, as ONNX Runtime would in Python.
    let mut batch = Vec::new();
    let model_sized = test_frame(w as u32, h as u32, args.cameras);
    for image in &model_sized.images {
        rgb8_to_chw(&image.data, &mut batch);
    }
    let mut output = Vec::new();

    // Interleaved, so both see the same load on a shared machine.
    let (bare_us, restore_us) = interleaved(
        args.warmup,
        args.iters,
        || {
            // The output copied out, as ONNX Runtime's Python `run` hands it back.
            bare.run_with(&batch, (args.cameras, h, w), |restored, _| {
                output.clear();
                output.extend_from_slice(restored);
            })
            .expect("bare run")
        },
        || {
            let mut copy = frame.clone();
            let outcome = restorer.restore(&mut copy);
            assert_eq!(
                outcome.failed_images, 0,
                "restore failed during the benchmark"
            );
        },
    );
    let summary = serde_json::json!({
        "model": args.model.display().to_string(),
        "frame": format!("{}x{}", args.width, args.height),
        "run_size": format!("{w}x{h}"),
        "cameras": args.cameras,
        "threads": args.threads,
        "iters": args.iters,
        "bare_run_us": summary(&bare_us),
        "restore_us": summary(&restore_us),
    });
    println!("{summary}");
    Ok(())
}

fn test_frame(width: u32, height: u32, cameras: usize) -> Frame {
    let images = (0..cameras)
        .map(|camera| {
            let data = (0..width * height * 3)
                .map(|i| ((i as usize * 31 + camera * 17) % 256) as u8)
                .collect();
            Image {
                camera: format!("camera{camera}"),
                width,
                height,
                encoding: Encoding::Rgb8 as i32,
                data,
            }
        })
        .collect();
    Frame {
        images,
        ..Frame::default()
    }
}

/// Times `a` and `b` alternately, `iters` times each after `warmup` rounds, in microseconds.
fn interleaved(
    warmup: usize,
    iters: usize,
    mut a: impl FnMut(),
    mut b: impl FnMut(),
) -> (Vec<f64>, Vec<f64>) {
    let micros = |body: &mut dyn FnMut()| {
        let started = Instant::now();
        body();
        started.elapsed().as_secs_f64() * 1e6
    };
    for _ in 0..warmup {
        a();
        b();
    }
    (0..iters).map(|_| (micros(&mut a), micros(&mut b))).unzip()
}

fn summary(samples: &[f64]) -> serde_json::Value {
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    serde_json::json!({ "p50": at(0.5), "p90": at(0.9), "min": sorted[0], "max": sorted[sorted.len() - 1] })
}

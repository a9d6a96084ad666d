//! `crt-probe`: publishes synthetic frames (a deterministic gradient) on a key, stamping a hop.
//! For checking a deployment's wiring and for cross-language tests.
//!
//! `crt-probe --key robot/cam/raw --count 10 --width 64 --height 48 --cameras corner2`

use std::time::Duration;

use anyhow::{bail, Result};
use clap::Parser;
use crt_bus::wire::{now_unix_ns, Encoding, Frame, Image};
use crt_bus::{keys, BusArgs, HopPublisher};

#[derive(Parser)]
#[command(about = "Publish synthetic frames on a key")]
struct Args {
    #[arg(long, default_value = keys::CAM_RAW)]
    key: String,
    #[arg(long, default_value_t = 1)]
    count: u64,
    #[arg(long, default_value_t = 64)]
    width: u32,
    #[arg(long, default_value_t = 64)]
    height: u32,
    /// Camera names, comma-separated: one image per camera.
    #[arg(long, value_delimiter = ',', default_value = "corner2")]
    cameras: Vec<String>,
    #[arg(long, default_value_t = 0)]
    episode: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Pause between frames.
    #[arg(long, default_value_t = 50)]
    period_ms: u64,
    /// Give up if no subscriber appears within this long.
    #[arg(long, default_value_t = 10.0)]
    wait_subscriber_s: f64,
    #[command(flatten)]
    bus: BusArgs,
}

#[tokio::main]
async fn main() -> Result<()> {
    crt_bus::logging::init();
    let args = Args::parse();
    let session = args.bus.open().await?;
    let publisher = HopPublisher::declare(&session, &args.key, "crt-probe").await?;
    if !publisher
        .wait_for_subscriber(Duration::from_secs_f64(args.wait_subscriber_s))
        .await?
    {
        bail!(
            "no subscriber on {} within {} s",
            args.key,
            args.wait_subscriber_s
        );
    }
    for step in 0..args.count {
        let mut frame = synthetic_frame(&args, step);
        publisher.publish(&mut frame, now_unix_ns()).await?;
        tokio::time::sleep(Duration::from_millis(args.period_ms)).await;
    }
    session
        .close()
        .await
        .map_err(|err| anyhow::anyhow!("{err}"))?;
    Ok(())
}

/// Pixel (x, y) of camera c at step s is (x + s, y + 2s, c * 40) mod 256: any reordering or
/// truncation on the way shows in the checksum.
fn synthetic_frame(args: &Args, step: u64) -> Frame {
    let images = args
        .cameras
        .iter()
        .enumerate()
        .map(|(camera_index, camera)| {
            let mut data = Vec::with_capacity((args.width * args.height * 3) as usize);
            for y in 0..args.height as u64 {
                for x in 0..args.width as u64 {
                    data.extend_from_slice(&[
                        (x + step) as u8,
                        (y + 2 * step) as u8,
                        (camera_index as u64 * 40) as u8,
                    ]);
                }
            }
            Image {
                camera: camera.clone(),
                width: args.width,
                height: args.height,
                encoding: Encoding::Rgb8 as i32,
                data: data.into(),
            }
        })
        .collect();
    Frame {
        episode: args.episode,
        step,
        seed: args.seed,
        images,
        state: vec![step as f32, 0.5],
        instruction: "probe".into(),
        task: "probe".into(),
        ..Frame::default()
    }
}

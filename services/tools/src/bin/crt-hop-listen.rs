//! `crt-hop-listen`: the receiving end of a hop measured across processes (e.g. a Python
//! publisher to this Rust subscriber), timed the way `crt-transport-bench` times a hop.
//!
//! For each frame on `--key`: the hop is from the publisher's last hop stamp (`send_unix_ns`,
//! taken as its `publish` begins, before encoding) to the moment `LatestSubscriber::recv` hands
//! over the validated frame here; both ends read the same host's wall clock. Then a memcpy of
//! the frame's pixel bytes, timed in this process as the reference, and an `Action` with the
//! frame's step on `--key`/ack, so the publisher sends the next frame only after this one
//! arrived: one frame in flight, nothing queued or dropped. After `--frames` frames (the first
//! `--warmup` not measured) it writes the percentiles as one JSON object and exits.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use clap::Parser;
use crt_bus::wire::{now_unix_ns, Action, Frame};
use crt_bus::{BusArgs, HopPublisher, LatestSubscriber, Limits};
use crt_tools::percentiles::stats;

#[derive(Parser)]
#[command(about = "Times hops from another process's publisher to a Rust subscriber")]
struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// The key frames arrive on; acknowledgements go to KEY/ack.
    #[arg(long, default_value = "bench/frames")]
    key: String,
    /// Frames to receive in all.
    #[arg(long, default_value_t = 220)]
    frames: usize,
    /// Of which the first are not measured.
    #[arg(long, default_value_t = 20)]
    warmup: usize,
    /// Give up when no frame came for this long.
    #[arg(long, default_value_t = 30.0)]
    timeout_s: f64,
    /// Write the result here (default: standard output).
    #[arg(long)]
    json: Option<std::path::PathBuf>,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    crt_bus::logging::init();
    let args = Args::parse();
    let session = args.bus.open().await?;
    let frames = LatestSubscriber::<Frame>::declare(&session, &args.key, Limits::default()).await?;
    let acks =
        HopPublisher::declare(&session, &format!("{}/ack", args.key), "crt-hop-listen").await?;
    eprintln!("crt-hop-listen: ready on {}", args.key);

    let (mut hop, mut memcpy) = (Vec::new(), Vec::new());
    let mut destination = Vec::new();
    let mut pixel_bytes = 0;
    for index in 0..args.frames {
        let received = tokio::time::timeout(Duration::from_secs_f64(args.timeout_s), frames.recv())
            .await
            .map_err(|_| anyhow::anyhow!("no frame {index} within {} s", args.timeout_s))?;
        let arrived = now_unix_ns();
        let Some(sent) = received.message.hops.last().map(|h| h.send_unix_ns) else {
            bail!("frame {index} carries no hop stamp");
        };
        let source: Vec<&[u8]> = received
            .message
            .images
            .iter()
            .map(|i| &i.data[..])
            .collect();
        pixel_bytes = source.iter().map(|s| s.len()).sum();
        destination.resize(pixel_bytes, 0u8);
        let start = Instant::now();
        let mut offset = 0;
        for part in &source {
            destination[offset..offset + part.len()].copy_from_slice(std::hint::black_box(part));
            offset += part.len();
        }
        std::hint::black_box(&mut destination);
        let copy_time = start.elapsed();
        if index >= args.warmup {
            hop.push(Duration::from_nanos(arrived.saturating_sub(sent)));
            memcpy.push(copy_time);
        }
        let mut ack = Action {
            episode: received.message.episode,
            step: received.message.step,
            ..Action::default()
        };
        acks.publish(&mut ack, arrived).await?;
    }
    let (hop, memcpy) = (stats(&mut hop), stats(&mut memcpy));
    let result = serde_json::json!({
        "key": args.key,
        "frames_measured": args.frames - args.warmup.min(args.frames),
        "pixel_bytes": pixel_bytes,
        "shm": args.bus.shm_enabled()?,
        // How many came as references into the publisher's shared memory (the rest as bytes).
        "arrived_in_shm": frames.stats().arrived_in_shm(),
        "hop_p50_us": hop.p50,
        "hop_p90_us": hop.p90,
        "hop_p99_us": hop.p99,
        "memcpy_p50_us": memcpy.p50,
        "hop_over_memcpy": hop.p50 / memcpy.p50,
    });
    let text = serde_json::to_string_pretty(&result)? + "\n";
    match &args.json {
        Some(path) => std::fs::write(path, text)?,
        None => print!("{text}"),
    }
    session
        .close()
        .await
        .map_err(|err| anyhow::anyhow!("closing the Zenoh session: {err}"))
}

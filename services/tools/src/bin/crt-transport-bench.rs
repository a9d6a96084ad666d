//! `crt-transport-bench`: what one Zenoh hop costs, as a ratio to a plain memcpy of the same bytes.
//!
//! Two Zenoh sessions in this process (separate runtimes, joined over loopback TCP exactly as two
//! nodes are) exchange frames of one or more square RGB8 cameras. Per iteration, back to back and
//! so under the same machine load:
//!
//! - **memcpy**: `copy_from_slice` of the frame's pixel bytes into a preallocated buffer;
//! - **codec**: protobuf encode + `decode_checked` (size check, decode, validate), no transport;
//! - **hop**: `HopPublisher::publish` (hop stamp, encode, put with congestion control BLOCK) until
//!   the other session's `LatestSubscriber::recv` hands over the validated frame — what a node
//!   pays per hop. One frame in flight at a time, so nothing is dropped or queued.
//!
//! Each run reports p50/p90/p99 per configuration and the ratio hop/memcpy of that run's p50s;
//! the summary is the median over runs. Build and run in release:
//!
//! `cargo run --release -p crt-tools --bin crt-transport-bench -- --runs 5 --json out.json`
//!
//! Shared memory: the workspace's lean zenoh build (`transport_tcp` only) has no SHM transport
//! (zenoh's `shared-memory` + `unstable` features), so every hop here is TCP over loopback.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use clap::Parser;
use crt_bus::wire::{now_unix_ns, Encoding, Frame, Image};
use crt_bus::{BusArgs, HopPublisher, LatestSubscriber, Limits, WireMessage};
use prost::Message;

#[derive(Parser)]
#[command(about = "Per-hop Zenoh transport cost against memcpy, for camera-sized frames")]
struct Args {
    /// Square frame sides to measure.
    #[arg(long, value_delimiter = ',', default_value = "224,360,480")]
    sizes: Vec<u32>,
    /// Camera counts per frame to measure.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    cameras: Vec<usize>,
    /// Independent runs (the summary is their median).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Measured iterations per configuration and run.
    #[arg(long, default_value_t = 200)]
    iters: usize,
    /// Unmeasured iterations first.
    #[arg(long, default_value_t = 20)]
    warmup: usize,
    /// Loopback rendezvous port of the two sessions (default: a free one).
    #[arg(long)]
    port: Option<u16>,
    /// Also write every run's numbers and the summary as JSON here.
    #[arg(long)]
    json: Option<std::path::PathBuf>,
}

#[derive(Clone, Copy)]
struct Config {
    side: u32,
    cameras: usize,
}

impl Config {
    fn pixel_bytes(&self) -> usize {
        (self.side * self.side * 3) as usize * self.cameras
    }
    fn label(&self) -> String {
        format!("{0}x{0} x{1}", self.side, self.cameras)
    }
}

/// Percentiles of one series, in microseconds.
#[derive(Clone, Copy, Default)]
struct Stats {
    p50: f64,
    p90: f64,
    p99: f64,
}

fn stats(samples: &mut [Duration]) -> Stats {
    samples.sort();
    let at = |q: f64| {
        let index = ((samples.len() - 1) as f64 * q).round() as usize;
        samples[index].as_secs_f64() * 1e6
    };
    Stats {
        p50: at(0.50),
        p90: at(0.90),
        p99: at(0.99),
    }
}

struct RunResult {
    memcpy: Stats,
    codec: Stats,
    hop: Stats,
}

impl RunResult {
    fn hop_ratio(&self) -> f64 {
        self.hop.p50 / self.memcpy.p50
    }
    fn codec_ratio(&self) -> f64 {
        self.codec.p50 / self.memcpy.p50
    }
}

fn frame(config: Config, step: u64) -> Frame {
    let names = [
        "agentview",
        "wrist",
        "cam2",
        "cam3",
        "cam4",
        "cam5",
        "cam6",
        "cam7",
    ];
    let images = (0..config.cameras)
        .map(|c| Image {
            camera: names[c % names.len()].into(),
            width: config.side,
            height: config.side,
            encoding: Encoding::Rgb8 as i32,
            data: (0..config.side * config.side * 3)
                .map(|i| (i as u64 + step * 7 + c as u64 * 40) as u8)
                .collect(),
        })
        .collect();
    Frame {
        episode: 1,
        step,
        images,
        state: vec![0.0; 9],
        instruction: "benchmark".into(),
        task: "bench".into(),
        ..Frame::default()
    }
}

struct Link {
    _sessions: (zenoh::Session, zenoh::Session),
    publisher: HopPublisher,
    subscriber: LatestSubscriber<Frame>,
}

async fn link(port: u16) -> Result<Link> {
    let bus = BusArgs::loopback(port);
    let receiver = bus.open().await?;
    let sender = bus.open().await?;
    let subscriber =
        LatestSubscriber::<Frame>::declare(&receiver, "bench/frames", Limits::default()).await?;
    let publisher = HopPublisher::declare(&sender, "bench/frames", "bench").await?;
    if !publisher
        .wait_for_subscriber(Duration::from_secs(10))
        .await?
    {
        bail!("the two loopback sessions never met on port {port}");
    }
    Ok(Link {
        _sessions: (sender, receiver),
        publisher,
        subscriber,
    })
}

async fn measure(link: &Link, config: Config, args: &Args) -> Result<RunResult> {
    let mut message = frame(config, 0);
    let source: Vec<u8> = message
        .images
        .iter()
        .flat_map(|i| i.data.iter().copied())
        .collect();
    let mut destination = vec![0u8; source.len()];
    let (mut memcpy, mut codec, mut hop) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..args.warmup + args.iters {
        let measured = i >= args.warmup;

        let start = Instant::now();
        destination.copy_from_slice(std::hint::black_box(&source));
        std::hint::black_box(&mut destination);
        let copy_time = start.elapsed();

        let start = Instant::now();
        let bytes = message.encode_to_vec();
        let decoded = Frame::decode_checked(std::hint::black_box(&bytes), &Limits::default())?;
        let codec_time = start.elapsed();
        std::hint::black_box(decoded);

        message.step = i as u64;
        message.hops.clear();
        let start = Instant::now();
        link.publisher.publish(&mut message, now_unix_ns()).await?;
        let received = tokio::time::timeout(Duration::from_secs(10), link.subscriber.recv())
            .await
            .map_err(|_| anyhow::anyhow!("{}: frame {i} never arrived", config.label()))?;
        let hop_time = start.elapsed();
        if received.message.step != i as u64 {
            bail!(
                "{}: expected step {i}, got {}",
                config.label(),
                received.message.step
            );
        }

        if measured {
            memcpy.push(copy_time);
            codec.push(codec_time);
            hop.push(hop_time);
        }
    }
    Ok(RunResult {
        memcpy: stats(&mut memcpy),
        codec: stats(&mut codec),
        hop: stats(&mut hop),
    })
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    crt_bus::logging::init();
    let args = Args::parse();
    let port = match args.port {
        Some(port) => port,
        None => std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port(),
    };
    let link = link(port).await?;
    let configs: Vec<Config> = args
        .sizes
        .iter()
        .flat_map(|&side| {
            args.cameras
                .iter()
                .map(move |&cameras| Config { side, cameras })
        })
        .collect();

    // runs[config][run]
    let mut results: Vec<Vec<RunResult>> = configs.iter().map(|_| Vec::new()).collect();
    for run in 0..args.runs {
        for (index, &config) in configs.iter().enumerate() {
            let result = measure(&link, config, &args).await?;
            eprintln!(
                "run {run} {:>12}: memcpy {:7.1} us  codec {:7.1} us  hop {:7.1} us (p99 {:7.1})  hop/memcpy {:5.1}",
                config.label(),
                result.memcpy.p50,
                result.codec.p50,
                result.hop.p50,
                result.hop.p99,
                result.hop_ratio()
            );
            results[index].push(result);
        }
    }

    println!(
        "| frame | pixel bytes | memcpy p50 µs | codec p50 µs | hop p50 µs | hop p90 µs | hop p99 µs | hop / memcpy | (range over runs) | codec / memcpy | (hop − codec) / memcpy |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut summary = Vec::new();
    for (config, runs) in configs.iter().zip(&results) {
        let pick = |f: &dyn Fn(&RunResult) -> f64| median(runs.iter().map(f).collect());
        let row = serde_json::json!({
            "side": config.side,
            "cameras": config.cameras,
            "pixel_bytes": config.pixel_bytes(),
            "memcpy_p50_us": pick(&|r| r.memcpy.p50),
            "codec_p50_us": pick(&|r| r.codec.p50),
            "hop_p50_us": pick(&|r| r.hop.p50),
            "hop_p90_us": pick(&|r| r.hop.p90),
            "hop_p99_us": pick(&|r| r.hop.p99),
            "hop_over_memcpy": pick(&|r| r.hop_ratio()),
            "codec_over_memcpy": pick(&|r| r.codec_ratio()),
            "transport_over_memcpy": pick(&|r| (r.hop.p50 - r.codec.p50) / r.memcpy.p50),
            "hop_over_memcpy_per_run": runs.iter().map(RunResult::hop_ratio).collect::<Vec<_>>(),
            "hop_p50_us_per_run": runs.iter().map(|r| r.hop.p50).collect::<Vec<_>>(),
            "memcpy_p50_us_per_run": runs.iter().map(|r| r.memcpy.p50).collect::<Vec<_>>(),
        });
        let ratios: Vec<f64> = runs.iter().map(RunResult::hop_ratio).collect();
        let lowest = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        let highest = ratios.iter().copied().fold(0.0, f64::max);
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {lowest:.1}–{highest:.1} | {:.1} | {:.1} |",
            config.label(),
            config.pixel_bytes(),
            row["memcpy_p50_us"].as_f64().unwrap(),
            row["codec_p50_us"].as_f64().unwrap(),
            row["hop_p50_us"].as_f64().unwrap(),
            row["hop_p90_us"].as_f64().unwrap(),
            row["hop_p99_us"].as_f64().unwrap(),
            row["hop_over_memcpy"].as_f64().unwrap(),
            row["codec_over_memcpy"].as_f64().unwrap(),
            row["transport_over_memcpy"].as_f64().unwrap(),
        );
        summary.push(row);
    }
    if let Some(path) = &args.json {
        let document = serde_json::json!({
            "runs": args.runs,
            "iters": args.iters,
            "warmup": args.warmup,
            "shared_memory": false,
            "transport": "tcp/127.0.0.1 (zenoh 1.10.2, features = [transport_tcp])",
            "summary": summary,
        });
        std::fs::write(path, serde_json::to_string_pretty(&document)? + "\n")?;
    }
    Ok(())
}

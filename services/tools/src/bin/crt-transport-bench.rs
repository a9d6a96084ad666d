//! `crt-transport-bench`: what one Zenoh hop costs, as a ratio to a plain memcpy of the same bytes.
//!
//! Two Zenoh sessions in this process (separate runtimes, joined over loopback TCP exactly as two
//! nodes are) exchange frames of one or more square RGB8 cameras. Per iteration, back to back and
//! so under the same machine load:
//!
//! - **memcpy**: `copy_from_slice` of the frame's pixel bytes into a preallocated buffer;
//! - **codec**: protobuf encode + `decode_checked` (size check, decode, validate), no transport;
//! - **hop (TCP)**: `HopPublisher::publish` (hop stamp, encode, put with congestion control
//!   BLOCK) until the other session's `LatestSubscriber::recv` hands over the validated frame —
//!   what a node pays per hop — with shared memory off in both sessions;
//! - **hop (SHM)**: the same over a second pair of sessions with shared memory on, the publisher
//!   encoding into its pool and the subscriber decoding in place.
//!
//! One frame in flight at a time, so nothing is dropped or queued.
//!
//! Each run reports p50/p90/p99 per configuration and the ratio hop/memcpy of that run's p50s;
//! the summary is the median over runs. Build and run in release:
//!
//! `cargo run --release -p crt-tools --bin crt-transport-bench -- --runs 5 --json out.json`

use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use clap::Parser;
use crt_bus::config::Switch;
use crt_bus::wire::{now_unix_ns, Encoding, Frame, Image};
use crt_bus::{BusArgs, HopPublisher, LatestSubscriber, Limits, WireMessage};
use crt_tools::percentiles::{median, stats, Stats};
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

struct RunResult {
    memcpy: Stats,
    codec: Stats,
    hop: Stats,
    shm: Stats,
    /// Frames the SHM link sent the network way because its pool was full (should be 0).
    shm_fallbacks: u64,
}

impl RunResult {
    fn hop_ratio(&self) -> f64 {
        self.hop.p50 / self.memcpy.p50
    }
    fn shm_ratio(&self) -> f64 {
        self.shm.p50 / self.memcpy.p50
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

/// Two sessions on their own loopback bus, shared memory on (the publisher writing into its
/// pool) or off.
async fn link(port: u16, shm: Switch) -> Result<Link> {
    let bus = BusArgs {
        shm: Some(shm),
        ..BusArgs::loopback(port)
    };
    let receiver = bus.open().await?;
    let sender = bus.open().await?;
    let subscriber =
        LatestSubscriber::<Frame>::declare(&receiver, "bench/frames", Limits::default()).await?;
    let publisher = HopPublisher::declare(&sender, "bench/frames", "bench")
        .await?
        .with_shm(bus.frame_pool()?);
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

/// Publishes `message` on `link` and waits until it comes out of the other end.
async fn hop(link: &Link, message: &mut Frame, label: &str) -> Result<Duration> {
    let step = message.step;
    message.hops.clear();
    let start = Instant::now();
    link.publisher.publish(message, now_unix_ns()).await?;
    let received = tokio::time::timeout(Duration::from_secs(10), link.subscriber.recv())
        .await
        .map_err(|_| anyhow::anyhow!("{label}: frame {step} never arrived"))?;
    let elapsed = start.elapsed();
    if received.message.step != step {
        bail!(
            "{label}: expected step {step}, got {}",
            received.message.step
        );
    }
    Ok(elapsed)
}

async fn measure(links: &Links, config: Config, args: &Args) -> Result<RunResult> {
    let mut message = frame(config, 0);
    let source: Vec<u8> = message
        .images
        .iter()
        .flat_map(|i| i.data.iter().copied())
        .collect();
    let mut destination = vec![0u8; source.len()];
    let (mut memcpy, mut codec, mut tcp, mut shm) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let fallbacks_before = shm_fallbacks(&links.shm);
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
        let tcp_time = hop(&links.tcp, &mut message, &format!("{} tcp", config.label())).await?;
        let shm_time = hop(&links.shm, &mut message, &format!("{} shm", config.label())).await?;

        if measured {
            memcpy.push(copy_time);
            codec.push(codec_time);
            tcp.push(tcp_time);
            shm.push(shm_time);
        }
    }
    Ok(RunResult {
        memcpy: stats(&mut memcpy),
        codec: stats(&mut codec),
        hop: stats(&mut tcp),
        shm: stats(&mut shm),
        shm_fallbacks: shm_fallbacks(&links.shm) - fallbacks_before,
    })
}

fn shm_fallbacks(link: &Link) -> u64 {
    link.publisher
        .shm()
        .map_or(0, |pool| pool.stats().fallbacks())
}

struct Links {
    tcp: Link,
    shm: Link,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    crt_bus::logging::init();
    let args = Args::parse();
    let free_port = || -> Result<u16> { Ok(crt_bus::config::free_loopback_port()?) };
    let tcp_port = match args.port {
        Some(port) => port,
        None => free_port()?,
    };
    let tcp = link(tcp_port, Switch::Off).await?;
    let shm = link(free_port()?, Switch::On).await?;
    let links = Links { tcp, shm };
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
            let result = measure(&links, config, &args).await?;
            eprintln!(
                "run {run} {:>12}: memcpy {:7.1} us  codec {:7.1} us  tcp {:7.1} us (p99 {:7.1}) x{:5.1}  shm {:7.1} us (p99 {:7.1}) x{:5.1}  shm fallbacks {}",
                config.label(),
                result.memcpy.p50,
                result.codec.p50,
                result.hop.p50,
                result.hop.p99,
                result.hop_ratio(),
                result.shm.p50,
                result.shm.p99,
                result.shm_ratio(),
                result.shm_fallbacks,
            );
            results[index].push(result);
        }
    }

    println!(
        "| frame | pixel bytes | memcpy p50 µs | codec p50 µs | TCP hop p50 µs | TCP p99 µs | TCP / memcpy | SHM hop p50 µs | SHM p90 µs | SHM p99 µs | SHM / memcpy | (range over runs) | SHM fallbacks |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut summary = Vec::new();
    for (config, runs) in configs.iter().zip(&results) {
        let pick = |f: &dyn Fn(&RunResult) -> f64| median(runs.iter().map(f).collect());
        let fallbacks: u64 = runs.iter().map(|r| r.shm_fallbacks).sum();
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
            "shm_p50_us": pick(&|r| r.shm.p50),
            "shm_p90_us": pick(&|r| r.shm.p90),
            "shm_p99_us": pick(&|r| r.shm.p99),
            "shm_over_memcpy": pick(&|r| r.shm_ratio()),
            "shm_fallbacks": fallbacks,
            "hop_over_memcpy_per_run": runs.iter().map(RunResult::hop_ratio).collect::<Vec<_>>(),
            "shm_over_memcpy_per_run": runs.iter().map(RunResult::shm_ratio).collect::<Vec<_>>(),
            "shm_p99_us_per_run": runs.iter().map(|r| r.shm.p99).collect::<Vec<_>>(),
            "hop_p50_us_per_run": runs.iter().map(|r| r.hop.p50).collect::<Vec<_>>(),
            "memcpy_p50_us_per_run": runs.iter().map(|r| r.memcpy.p50).collect::<Vec<_>>(),
        });
        let ratios: Vec<f64> = runs.iter().map(RunResult::shm_ratio).collect();
        let lowest = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        let highest = ratios.iter().copied().fold(0.0, f64::max);
        let value = |key: &str| row[key].as_f64().unwrap_or(f64::NAN);
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {lowest:.1}–{highest:.1} | {fallbacks} |",
            config.label(),
            config.pixel_bytes(),
            value("memcpy_p50_us"),
            value("codec_p50_us"),
            value("hop_p50_us"),
            value("hop_p99_us"),
            value("hop_over_memcpy"),
            value("shm_p50_us"),
            value("shm_p90_us"),
            value("shm_p99_us"),
            value("shm_over_memcpy"),
        );
        summary.push(row);
    }
    if let Some(path) = &args.json {
        let document = serde_json::json!({
            "runs": args.runs,
            "iters": args.iters,
            "warmup": args.warmup,
            "transports": {
                "tcp": "tcp/127.0.0.1, shared memory off (zenoh 1.10.2)",
                "shm": "zenoh shared memory (POSIX), publisher's own pool, subscriber decoding in place",
            },
            "summary": summary,
        });
        std::fs::write(path, serde_json::to_string_pretty(&document)? + "\n")?;
    }
    Ok(())
}

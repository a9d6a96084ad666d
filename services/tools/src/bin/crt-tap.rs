//! `crt-tap`: subscribes a frame key and prints one JSON line per valid frame; rejected payloads
//! are logged and counted, and the counts are printed to stderr at exit.
//!
//! `crt-tap --key robot/cam/restored [--count N] [--timeout-s S]`

use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use crt_bus::wire::Frame;
use crt_bus::{keys, BusArgs, LatestSubscriber, Limits};

#[derive(Parser)]
#[command(about = "Print a JSON line per frame received on a key")]
struct Args {
    /// Key expression to subscribe.
    #[arg(long, default_value = keys::CAM_RAW)]
    key: String,
    /// Exit after this many frames (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    count: Option<u64>,
    /// Exit with status 1 if no frame arrives for this long.
    #[arg(long, value_name = "SECONDS")]
    timeout_s: Option<f64>,
    #[command(flatten)]
    bus: BusArgs,
}

#[tokio::main]
async fn main() -> Result<()> {
    crt_bus::logging::init();
    let args = Args::parse();
    let session = args.bus.open().await?;
    let subscriber =
        LatestSubscriber::<Frame>::declare(&session, &args.key, Limits::default()).await?;
    // Tell a test driver (or a person) that we are subscribed and it can start publishing.
    eprintln!("crt-tap: subscribed to {}", args.key);

    let outcome = tokio::select! {
        outcome = tap(&subscriber, &args) => outcome,
        () = crt_bus::shutdown::signal() => Ok(()),
    };
    eprintln!("crt-tap: {:?}", subscriber.stats().snapshot());
    session
        .close()
        .await
        .map_err(|err| anyhow::anyhow!("{err}"))?;
    outcome
}

async fn tap(subscriber: &LatestSubscriber<Frame>, args: &Args) -> Result<()> {
    let mut seen = 0;
    while args.count.is_none_or(|count| seen < count) {
        let received = match args.timeout_s {
            Some(seconds) => {
                tokio::time::timeout(Duration::from_secs_f64(seconds), subscriber.recv())
                    .await
                    .map_err(|_| anyhow::anyhow!("no frame on {} within {seconds} s", args.key))?
            }
            None => subscriber.recv().await,
        };
        let summary = crt_tools::frame_summary(&args.key, &received.message, received.recv_unix_ns);
        println!("{summary}");
        seen += 1;
    }
    Ok(())
}

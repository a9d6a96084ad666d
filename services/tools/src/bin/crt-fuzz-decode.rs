//! `crt-fuzz-decode`: runs the seeded mutation fuzzer of `crt_bus::fuzz` on frame and action
//! decoding for a while and prints the exec count. CI runs a bounded amount through
//! `cargo test`; run this by hand for longer:
//!
//! `crt-fuzz-decode --seconds 600 --seed 1`

use std::time::{Duration, Instant};

use clap::Parser;
use crt_bus::{fuzz, Limits};

#[derive(Parser)]
struct Args {
    #[arg(long, default_value_t = 60)]
    seconds: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn main() {
    let args = Args::parse();
    let deadline = Instant::now() + Duration::from_secs(args.seconds);
    let mut total = fuzz::FuzzReport::default();
    let mut round = 0;
    while Instant::now() < deadline {
        let report = fuzz::run(args.seed.wrapping_add(round), 10_000, &Limits::default());
        total.execs += report.execs;
        total.accepted += report.accepted;
        for (kind, count) in report.rejected {
            *total.rejected.entry(kind).or_default() += count;
        }
        round += 1;
    }
    println!(
        "{}",
        serde_json::json!({
            "seconds": args.seconds,
            "seed": args.seed,
            "execs": total.execs,
            "accepted": total.accepted,
            "rejected": total.rejected,
        })
    );
}

//! `crt-health`: asks nodes for their health (`crt.v1.NodeHealth` on `robot/health/<node>`) and
//! prints one JSON line per report (see `crt_tools::health_summary`): the one probe a person or
//! a script uses to read any node's health, Rust or Python.
//!
//! `crt-health [NODE]... [--patience-s S]`
//!
//! With node names, each is asked in turn until it answers or the patience runs out. With none,
//! `robot/health/**` is asked until some node answers, and every node that answered that query
//! is printed. Exit status 1 if a named node did not answer, nobody answered the wildcard, or a
//! reply was not a `NodeHealth` (each said on stderr); the reports that did come are printed.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use crt_bus::health::{self, ReadError};
use crt_bus::{keys, query, BusArgs};

#[derive(Parser)]
#[command(about = "Print each node's health report as a JSON line")]
struct Args {
    /// Node names (the last segment of robot/health/<node>); none: every node on the bus.
    nodes: Vec<String>,
    /// How long to keep asking a node that does not answer (discovery may still be under way).
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    patience_s: f64,
    #[command(flatten)]
    bus: BusArgs,
}

#[tokio::main]
async fn main() -> ExitCode {
    crt_bus::logging::init();
    let args = Args::parse();
    let session = match args.bus.open().await {
        Ok(session) => session,
        Err(err) => {
            eprintln!("crt-health: error: {err:#}");
            return ExitCode::FAILURE;
        }
    };
    let patience = Duration::from_secs_f64(args.patience_s.max(0.0));
    let reports = if args.nodes.is_empty() {
        every_node(&session, patience).await
    } else {
        let mut reports = Vec::new();
        for node in &args.nodes {
            reports.push(health::read(&session, node, patience).await);
        }
        reports
    };
    let mut failed = false;
    for report in reports {
        match report {
            Ok(health) => println!("{}", crt_tools::health_summary(&health)),
            Err(err) => {
                eprintln!("crt-health: {err}");
                failed = true;
            }
        }
    }
    if let Err(err) = session.close().await {
        eprintln!("crt-health: closing the Zenoh session: {err}");
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

/// Every reply to one query on `robot/health/**`, in the order they came.
async fn every_node(
    session: &zenoh::Session,
    patience: Duration,
) -> Vec<Result<health::NodeHealth, ReadError>> {
    match query::ask_all(session, keys::HEALTH_ALL, None, patience).await {
        Ok(replies) => replies.iter().map(health::parse).collect(),
        Err(unanswered) => vec![Err(unanswered.into())],
    }
}

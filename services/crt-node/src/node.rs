//! The node's life: load the model (refusing a bad one before touching the bus), subscribe,
//! restore, publish, answer health queries, stop on SIGINT/SIGTERM.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use crt_bus::health::{Component, HealthQueryable};
use crt_bus::wire::{now_unix_ns, Frame};
use crt_bus::{HopPublisher, LatestSubscriber, Limits};

use crate::cli::Args;
use crate::detector::Detector;
use crate::health::{Health, Setup};
use crate::model::{LoadOptions, RestorationModel};
use crate::restorer::{Gate, Restorer};
use crate::runtime;

/// The `program` of this node's health report.
pub const PROGRAM: &str = "crt-node";

pub async fn run(args: Args) -> Result<()> {
    let started_unix_ns = now_unix_ns();
    let library = runtime::locate(args.ort_lib.as_deref())?;
    let environment = runtime::environment(&library)?;
    let options = LoadOptions {
        threads: args.threads,
        provider: args.provider,
    };
    let model = RestorationModel::load(environment, &args.model, &options)?;
    let detector = match &args.detector {
        Some(path) => Some(Detector::load(environment, path, &options)?),
        None => None,
    };
    let gate = args.gate(detector.as_ref().and_then(|d| d.calibrated_threshold));
    if let Gate::Detect { threshold } = gate {
        let source = if args.threshold.is_some() {
            "--threshold"
        } else if detector
            .as_ref()
            .is_some_and(|d| d.calibrated_threshold.is_some())
        {
            "the detector's calibration"
        } else {
            "the default"
        };
        tracing::info!(threshold, source, "detect gate");
    }
    let mut restorer = Restorer::new(model, detector, gate)?;
    let setup = setup(&args, &restorer, gate);

    let session = args.bus.open().await?;
    let subscriber =
        LatestSubscriber::<Frame>::declare(&session, &args.input, Limits::default()).await?;
    let pool = args.bus.frame_pool()?;
    let publisher = HopPublisher::declare(&session, &args.output, &args.name)
        .await?
        .with_shm(pool.clone());
    let health = Arc::new(Health::new(setup, subscriber.stats()).with_shm(pool));
    // Served from a task of its own, not from the loop below: an inference can hold the loop
    // for a long time, and a health query must be answered meanwhile (that is when it matters).
    let reporter = health.clone();
    let health_server = HealthQueryable::declare(&session, &args.name, PROGRAM, started_unix_ns)
        .await?
        .serve(move || reporter.report());
    tracing::info!(input = %args.input, output = %args.output, health = %health_server.key(), "crt-node ready");

    let shutdown = crt_bus::shutdown::signal();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            received = subscriber.recv() => {
                let mut frame = received.message;
                let started = Instant::now();
                // Inference is CPU-bound and synchronous: keep it off the async workers' backs.
                let outcome = tokio::task::block_in_place(|| restorer.restore(&mut frame));
                let inference_us = started.elapsed().as_micros() as u64;
                // Counted before the put, so whoever receives the frame and then asks for health
                // sees it counted; the hop time runs from receipt to the moment of sending.
                let hop_us = now_unix_ns().saturating_sub(received.recv_unix_ns) / 1_000;
                health.record(inference_us, hop_us, outcome.failed_images, outcome.passed_images);
                publisher.publish(&mut frame, received.recv_unix_ns).await?;
            }
            () = &mut shutdown => break,
        }
    }
    // The last report, as a query would have had it, then no more answers.
    let last = health_server.stamp(health.report());
    let reply_errors = health_server.reply_errors();
    drop(health_server);
    tracing::info!(health = ?last, health_reply_errors = reply_errors, "crt-node stopping");
    session
        .close()
        .await
        .map_err(|err| anyhow::anyhow!("{err}"))?;
    Ok(())
}

/// What the health report says the node runs: its keys, model and detector (paths as given on
/// the command line), gate, provider in use and threads.
fn setup(args: &Args, restorer: &Restorer, gate: Gate) -> Setup {
    let model = restorer.model();
    Setup {
        input_key: args.input.clone(),
        output_key: args.output.clone(),
        model: Component {
            role: "model".into(),
            id: model.id.clone(),
            sha256: model.sha256.clone(),
            path: args.model.display().to_string(),
        },
        detector: restorer
            .detector()
            .zip(args.detector.as_ref())
            .map(|(detector, path)| Component {
                role: "detector".into(),
                id: detector.id.clone(),
                sha256: detector.sha256.clone(),
                path: path.display().to_string(),
            }),
        gate,
        provider: format!("{:?}", model.provider).to_lowercase(),
        threads: args.threads,
    }
}

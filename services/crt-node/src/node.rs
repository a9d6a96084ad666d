//! The node's life: load the model (refusing a bad one before touching the bus), subscribe,
//! restore, publish, answer health queries, stop on SIGINT/SIGTERM.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use crt_bus::wire::{now_unix_ns, Frame};
use crt_bus::{keys, HopPublisher, LatestSubscriber, Limits};

use crate::cli::Args;
use crate::detector::Detector;
use crate::health::Health;
use crate::model::{LoadOptions, RestorationModel};
use crate::restorer::Restorer;
use crate::runtime;

pub async fn run(args: Args) -> Result<()> {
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
    let mut restorer = Restorer::new(model, detector, args.gate())?;
    let model = restorer.model();

    let session = args.bus.open().await?;
    let subscriber =
        LatestSubscriber::<Frame>::declare(&session, &args.input, Limits::default()).await?;
    let publisher = HopPublisher::declare(&session, &args.output, &args.name).await?;
    let health = Arc::new(Health::new(
        model.id.clone(),
        model.sha256.clone(),
        format!("{:?}", model.provider).to_lowercase(),
        args.gate().name().to_owned(),
        args.input.clone(),
        args.output.clone(),
        subscriber.stats(),
    ));
    let health_key = keys::health(&args.name);
    let queryable = session
        .declare_queryable(health_key.clone())
        .await
        .map_err(|err| anyhow::anyhow!("cannot declare {health_key}: {err}"))?;
    let health_task = tokio::spawn(serve_health(queryable, health.clone()));
    tracing::info!(input = %args.input, output = %args.output, health = %health_key, "crt-node ready");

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
    health_task.abort();
    tracing::info!(report = %health.report(), "crt-node stopping");
    session
        .close()
        .await
        .map_err(|err| anyhow::anyhow!("{err}"))?;
    Ok(())
}

async fn serve_health(
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    health: Arc<Health>,
) {
    while let Ok(query) = queryable.recv_async().await {
        let report = health.report().to_string();
        if let Err(err) = query.reply(query.key_expr().clone(), report).await {
            tracing::warn!("cannot answer health query: {err}");
        }
    }
}

//! The node: one loop over four sources — raw frames, config queries, health queries, the
//! shutdown signal.
//!
//! One task owns the engine, so a config change needs no lock and lands exactly between two
//! frames: every frame after the reply uses the new spec. Frames come through crt-bus's
//! latest-only subscriber (a slow node drops stale frames, counted, instead of queueing them,
//! and hostile payloads are counted rejections); queries through Zenoh's bounded FIFO.
//!
//! Health (`crt.v1.NodeHealth` on `robot/health/corrupt-node`) is answered from the same loop,
//! not from a task of its own: its `corruption` component is the spec in force, which lives in
//! the engine this loop owns, so a health reply read here always names the spec the next frame
//! gets (a copy shared with another task could lag a config change). The cost is that a health
//! query waits for the frame being corrupted, which takes milliseconds.

use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Result;
use crt_bus::health::{counters, Component, HealthQueryable, NodeHealth};
use crt_bus::wire::{now_unix_ns, Frame};
use crt_bus::{keys, HopPublisher, LatestSubscriber, Limits, Received, ShmPool, SubscriberStats};
use crt_corruption::Engine;
use prost::Message;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};

use crate::control::{parse_request, Active, Request};
use crate::corrupt::corrupt_frame;
use crate::{NODE_NAME, PROGRAM};

/// Counters of what the node did, readable while it runs.
#[derive(Debug, Default)]
pub struct NodeStats {
    pub published: AtomicU64,
    /// Frames the engine could not corrupt (dropped, never published half-done).
    pub failed: AtomicU64,
    pub config_changes: AtomicU64,
    pub config_refusals: AtomicU64,
}

pub struct Node {
    subscriber: LatestSubscriber<Frame>,
    publisher: HopPublisher,
    queryable: Queryable<FifoChannelHandler<Query>>,
    health: HealthQueryable,
    engine: Engine,
    stats: Arc<NodeStats>,
}

impl Node {
    /// Declares the subscriber, publisher and the config and health queryables on `session`.
    pub async fn declare(session: &zenoh::Session, settings: Active) -> Result<Self> {
        let started_unix_ns = now_unix_ns();
        let subscriber =
            LatestSubscriber::<Frame>::declare(session, keys::CAM_RAW, Limits::default()).await?;
        let publisher = HopPublisher::declare(session, keys::CAM_CORRUPTED, NODE_NAME).await?;
        let queryable = session
            .declare_queryable(keys::CONFIG_CORRUPT)
            .await
            .map_err(|err| anyhow::anyhow!("cannot declare {}: {err}", keys::CONFIG_CORRUPT))?;
        let health = HealthQueryable::declare(session, NODE_NAME, PROGRAM, started_unix_ns).await?;
        tracing::info!(spec = %settings.spec, seed = settings.seed, health = %health.key(), "corrupt-node ready");
        Ok(Self {
            subscriber,
            publisher,
            queryable,
            health,
            engine: Engine::new(settings.spec, settings.seed),
            stats: Arc::default(),
        })
    }

    /// Publishes corrupted frames through `pool` (shared memory with this host's receivers).
    pub fn with_shm(mut self, pool: Option<Arc<ShmPool>>) -> Self {
        self.publisher = self.publisher.with_shm(pool);
        self
    }

    /// The raw subscriber's counters (accepted, dropped, rejected by kind).
    pub fn subscriber_stats(&self) -> Arc<SubscriberStats> {
        self.subscriber.stats()
    }

    pub fn stats(&self) -> Arc<NodeStats> {
        self.stats.clone()
    }

    /// Serves until `shutdown` resolves. Only a failure of this node's own publisher ends it
    /// early; nothing a peer sends does.
    pub async fn run(mut self, shutdown: impl Future<Output = ()>) -> Result<()> {
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                () = &mut shutdown => {
                    tracing::info!(
                        health = ?self.health.stamp(self.report()),
                        health_reply_errors = self.health.reply_errors(),
                        "corrupt-node stopping"
                    );
                    return Ok(());
                }
                received = self.subscriber.recv() => self.handle_frame(received).await?,
                query = self.queryable.recv_async() => match query {
                    Ok(query) => self.handle_query(query).await,
                    Err(err) => anyhow::bail!("config queryable closed: {err}"),
                },
                query = self.health.recv() => self.health.answer(&query?, self.report()).await,
            }
        }
    }

    async fn handle_frame(&mut self, received: Received<Frame>) -> Result<()> {
        let Received {
            mut message,
            recv_unix_ns,
        } = received;
        if let Err(err) = corrupt_frame(&mut self.engine, &mut message) {
            self.stats.failed.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(
                episode = message.episode,
                step = message.step,
                "frame dropped: {err}"
            );
            return Ok(());
        }
        self.publisher.publish(&mut message, recv_unix_ns).await?;
        self.stats.published.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    async fn handle_query(&mut self, query: Query) {
        let payload = query.payload().map(|bytes| bytes.to_bytes());
        let answer = match parse_request(payload.as_deref()) {
            Ok(Request::Report) => Ok(self.current()),
            Ok(Request::Set(active)) => {
                tracing::info!(spec = %active.spec, seed = active.seed, "config changed");
                self.engine.set_spec(active.spec);
                self.engine.set_seed(active.seed);
                self.stats.config_changes.fetch_add(1, Ordering::Relaxed);
                Ok(self.current())
            }
            Err(reason) => {
                tracing::warn!("config refused: {reason}");
                self.stats.config_refusals.fetch_add(1, Ordering::Relaxed);
                Err(reason)
            }
        };
        let sent = match answer {
            Ok(config) => {
                query
                    .reply(query.key_expr().clone(), config.to_wire().encode_to_vec())
                    .await
            }
            Err(reason) => query.reply_err(reason).await,
        };
        if let Err(err) = sent {
            tracing::warn!("cannot answer config query: {err}");
        }
    }

    /// The health report as of now (name, program, pid and start time are stamped by the
    /// queryable): the raw subscriber's counts with frames published and frames the engine
    /// refused, the spec in force as the `corruption` component, seed and config counts.
    pub fn report(&self) -> NodeHealth {
        let load = |counter: &AtomicU64| counter.load(Ordering::Relaxed);
        NodeHealth {
            inputs: vec![self.subscriber.key().to_owned()],
            outputs: vec![self.publisher.key().to_owned()],
            messages: Some(counters(
                &self.subscriber.stats().snapshot(),
                load(&self.stats.published),
                load(&self.stats.failed),
            )),
            components: vec![Component {
                role: "corruption".into(),
                // Canonical (defaults spelled out), as in the frames' records and config replies.
                id: self.engine.spec().to_string(),
                ..Component::default()
            }],
            settings: [
                ("seed", self.engine.seed()),
                ("config_changes", load(&self.stats.config_changes)),
                ("config_refusals", load(&self.stats.config_refusals)),
            ]
            .into_iter()
            .map(|(name, value)| (name.to_owned(), value.to_string()))
            .chain(self.publisher.shm_settings())
            .collect(),
            ..NodeHealth::default()
        }
    }

    fn current(&self) -> Active {
        Active {
            spec: self.engine.spec().clone(),
            seed: self.engine.seed(),
        }
    }
}

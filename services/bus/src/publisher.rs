//! A publisher that stamps this node's hop on every message it sends.

use std::sync::Arc;

use anyhow::Result;
use prost::Message;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;

use crate::shm::ShmPool;
use crate::wire::{now_unix_ns, HasHops, Hop};

/// Publishes one key as one named node.
///
/// Frames are sent with congestion control BLOCK: dropping a frame silently inside the transport
/// would break lockstep evaluation, and the latest-only subscribers already bound what a slow
/// consumer holds. Express mode sends each message at once instead of batching it.
///
/// With a [`ShmPool`] ([`HopPublisher::with_shm`]) each message is encoded straight into shared
/// memory; receivers on this host then read it in place.
pub struct HopPublisher {
    node: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    shm: Option<Arc<ShmPool>>,
}

impl HopPublisher {
    pub async fn declare(session: &zenoh::Session, key: &str, node: &str) -> Result<Self> {
        let publisher = session
            .declare_publisher(key.to_owned())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .await
            .map_err(|err| anyhow::anyhow!("cannot declare publisher on {key}: {err}"))?;
        Ok(Self {
            node: node.to_owned(),
            publisher,
            shm: None,
        })
    }

    /// Encodes every message into `pool` from now on (`None`: into plain buffers).
    pub fn with_shm(mut self, pool: Option<Arc<ShmPool>>) -> Self {
        self.shm = pool;
        self
    }

    /// The shared-memory pool messages are encoded into, if any.
    pub fn shm(&self) -> Option<&ShmPool> {
        self.shm.as_deref()
    }

    /// This publisher's [`crate::shm::health_settings`].
    pub fn shm_settings(&self) -> Vec<(String, String)> {
        crate::shm::health_settings(self.shm())
    }

    /// Appends `Hop { node, recv_unix_ns, send: now }` to `message` and publishes it.
    ///
    /// `recv_unix_ns` is when this node received the input the message was made from (for a
    /// source, when it captured it); the hop's send time is taken just before encoding.
    pub async fn publish<M: Message + HasHops>(
        &self,
        message: &mut M,
        recv_unix_ns: u64,
    ) -> Result<()> {
        message.hops_mut().push(Hop {
            node: self.node.clone(),
            recv_unix_ns,
            send_unix_ns: now_unix_ns(),
        });
        let payload: ZBytes = match &self.shm {
            Some(pool) => pool.encode(message),
            None => message.encode_to_vec().into(),
        };
        self.publisher
            .put(payload)
            .await
            .map_err(|err| anyhow::anyhow!("cannot publish on {}: {err}", self.key()))
    }

    /// Publishes bytes as they are, with no hop: for tests and tools that speak raw payloads.
    pub async fn publish_raw(&self, payload: Vec<u8>) -> Result<()> {
        self.publisher
            .put(payload)
            .await
            .map_err(|err| anyhow::anyhow!("cannot publish on {}: {err}", self.key()))
    }

    /// Waits until at least one subscriber matches this key, or `timeout` passes.
    ///
    /// Zenoh delivers a put only to subscribers already known to this session, so a source that
    /// publishes before discovery finishes loses its first messages; sources call this first.
    /// Returns whether a subscriber was found.
    pub async fn wait_for_subscriber(&self, timeout: std::time::Duration) -> Result<bool> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let status = self
                .publisher
                .matching_status()
                .await
                .map_err(|err| anyhow::anyhow!("matching status of {}: {err}", self.key()))?;
            if status.matching() {
                return Ok(true);
            }
            if tokio::time::Instant::now() >= deadline {
                return Ok(false);
            }
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        }
    }

    pub fn key(&self) -> &str {
        self.publisher.key_expr().as_str()
    }

    pub fn node(&self) -> &str {
        &self.node
    }
}

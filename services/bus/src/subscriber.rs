//! A latest-only subscriber: sensor-data semantics.
//!
//! A node that falls behind must act on the newest frame, not on a backlog, so each subscriber
//! holds at most one undelivered payload. A payload that arrives before the previous one was
//! taken replaces it, and the replaced one is counted as dropped. Decoding happens on the
//! consumer's side, in [`LatestSubscriber::recv`], so Zenoh's callback thread only swaps a
//! pointer; payloads that fail [`WireMessage::decode_checked`] are counted, logged and skipped.

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Result;
use bytes::Bytes;
use tokio::sync::Notify;
use zenoh::bytes::ZBytes;

use crate::validate::{Limits, WireMessage};
use crate::wire::now_unix_ns;

/// A decoded, validated message and when it reached this process.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<T> {
    pub message: T,
    /// Unix nanoseconds at which Zenoh handed the payload to us: the hop's receive time.
    pub recv_unix_ns: u64,
}

/// Counters of one subscriber. Every payload that arrived is exactly one of: still pending,
/// accepted, rejected or dropped.
#[derive(Debug, Default)]
pub struct SubscriberStats {
    arrived: AtomicU64,
    /// Of those, the payloads that came as a reference into a sender's shared memory.
    arrived_in_shm: AtomicU64,
    accepted: AtomicU64,
    dropped: AtomicU64,
    rejected: AtomicU64,
    rejected_by_kind: Mutex<BTreeMap<&'static str, u64>>,
}

/// A point-in-time copy of [`SubscriberStats`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StatsSnapshot {
    pub arrived: u64,
    pub accepted: u64,
    pub dropped: u64,
    pub rejected: u64,
    pub rejected_by_kind: BTreeMap<&'static str, u64>,
}

impl SubscriberStats {
    /// Payloads that arrived in a sender's shared memory (read in place) rather than as bytes.
    pub fn arrived_in_shm(&self) -> u64 {
        self.arrived_in_shm.load(Ordering::Relaxed)
    }

    pub fn snapshot(&self) -> StatsSnapshot {
        StatsSnapshot {
            arrived: self.arrived.load(Ordering::Relaxed),
            accepted: self.accepted.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            rejected: self.rejected.load(Ordering::Relaxed),
            rejected_by_kind: lock(&self.rejected_by_kind).clone(),
        }
    }

    fn reject(&self, kind: &'static str) {
        self.rejected.fetch_add(1, Ordering::Relaxed);
        *lock(&self.rejected_by_kind).entry(kind).or_default() += 1;
    }
}

struct Pending {
    payload: ZBytes,
    recv_unix_ns: u64,
}

/// The single-entry mailbox between Zenoh's callback and the consumer.
#[derive(Default)]
struct Slot {
    latest: Mutex<Option<Pending>>,
    notify: Notify,
}

/// Subscribes one key and yields its newest valid message of type `T`.
pub struct LatestSubscriber<T> {
    key: String,
    limits: Limits,
    slot: Arc<Slot>,
    stats: Arc<SubscriberStats>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _message: PhantomData<fn() -> T>,
}

impl<T: WireMessage> LatestSubscriber<T> {
    /// Declares the subscriber on `session`. It lives until this value is dropped.
    pub async fn declare(session: &zenoh::Session, key: &str, limits: Limits) -> Result<Self> {
        let slot = Arc::new(Slot::default());
        let stats = Arc::new(SubscriberStats::default());
        let (callback_slot, callback_stats) = (slot.clone(), stats.clone());
        let subscriber = session
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                let pending = Pending {
                    payload: sample.payload().clone(),
                    recv_unix_ns: now_unix_ns(),
                };
                callback_stats.arrived.fetch_add(1, Ordering::Relaxed);
                if pending.payload.as_shm().is_some() {
                    callback_stats
                        .arrived_in_shm
                        .fetch_add(1, Ordering::Relaxed);
                }
                if lock(&callback_slot.latest).replace(pending).is_some() {
                    callback_stats.dropped.fetch_add(1, Ordering::Relaxed);
                }
                callback_slot.notify.notify_one();
            })
            .await
            .map_err(|err| anyhow::anyhow!("cannot subscribe to {key}: {err}"))?;
        Ok(Self {
            key: key.to_owned(),
            limits,
            slot,
            stats,
            _subscriber: subscriber,
            _message: PhantomData,
        })
    }

    /// Waits for the next payload that decodes and validates. Rejected payloads are counted and
    /// logged on the way; this never returns an error for what a peer sent.
    pub async fn recv(&self) -> Received<T> {
        loop {
            let pending = self.next_pending().await;
            let bytes = in_place(pending.payload);
            let len = bytes.len();
            match T::decode_checked_in_place(bytes, &self.limits) {
                Ok(message) => {
                    self.stats.accepted.fetch_add(1, Ordering::Relaxed);
                    return Received {
                        message,
                        recv_unix_ns: pending.recv_unix_ns,
                    };
                }
                Err(rejection) => {
                    self.stats.reject(rejection.kind());
                    tracing::warn!(
                        key = %self.key,
                        kind = rejection.kind(),
                        bytes = len,
                        "rejected payload: {rejection}"
                    );
                }
            }
        }
    }

    /// The counters, shared: read them from a health endpoint while `recv` runs.
    pub fn stats(&self) -> Arc<SubscriberStats> {
        self.stats.clone()
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    async fn next_pending(&self) -> Pending {
        loop {
            if let Some(pending) = lock(&self.slot.latest).take() {
                return pending;
            }
            // `notify_one` stores a permit when nobody waits, so a payload that lands between
            // the check above and this await still wakes us.
            self.slot.notify.notified().await;
        }
    }
}

/// The payload as one [`Bytes`] without copying it when it is one contiguous buffer (a
/// shared-memory buffer, or a message that came in one piece), so the images decoded from it
/// are views into it; a payload in several pieces is joined into a new buffer.
fn in_place(payload: ZBytes) -> Bytes {
    if payload.slices().nth(1).is_none() {
        Bytes::from_owner(Contiguous(payload))
    } else {
        Bytes::from(payload.to_bytes().into_owned())
    }
}

/// A [`ZBytes`] of at most one slice, as bytes. Holding it keeps the buffer alive (for shared
/// memory: out of the publisher's pool) until the last view into it is dropped.
struct Contiguous(ZBytes);

impl AsRef<[u8]> for Contiguous {
    fn as_ref(&self) -> &[u8] {
        self.0.slices().next().unwrap_or(&[])
    }
}

/// Locks a mutex, recovering the data if a panicking thread poisoned it: counters and a
/// mailbox stay meaningful either way.
fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{Encoding, Frame, Image};
    use crate::{ShmPool, WireMessage};

    #[test]
    fn a_shared_memory_payload_is_decoded_in_place() {
        let pool = ShmPool::new(1 << 20).unwrap();
        let sent = Frame {
            images: vec![Image {
                camera: "agentview".into(),
                width: 32,
                height: 32,
                encoding: Encoding::Rgb8 as i32,
                data: vec![7u8; 32 * 32 * 3].into(),
            }],
            ..Frame::default()
        };
        let payload = pool.encode(&sent);
        let buffer = payload
            .as_shm()
            .expect("in the pool")
            .as_ref()
            .as_ptr_range();
        let frame = Frame::decode_checked_in_place(in_place(payload), &Limits::default()).unwrap();
        assert_eq!(frame, sent);
        let pixels = frame.images[0].data.as_ptr_range();
        assert!(
            buffer.contains(&pixels.start) && pixels.end <= buffer.end,
            "the pixels were copied out of the shared buffer"
        );
    }

    #[test]
    fn a_payload_in_pieces_is_joined() {
        let mut writer = ZBytes::writer();
        writer.append(ZBytes::from(vec![1u8, 2]));
        writer.append(ZBytes::from(vec![3u8]));
        assert_eq!(&in_place(writer.finish())[..], &[1, 2, 3]);
    }
}

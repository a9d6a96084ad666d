//! Shared memory between nodes on one host: a publisher encodes each message once, straight into
//! a buffer of its own pool, and Zenoh hands every receiver on the host a reference to that
//! buffer instead of its bytes. The receiver decodes in place (`Image::data` is a view into the
//! buffer), so a frame's pixels are written once and copied by nobody on the way.
//!
//! A buffer goes back to the pool when the last receiver drops its frame. A pool with no room for
//! the next message (receivers holding many frames, or one frame larger than the pool) is not an
//! error: the message goes over the network path as before, and [`ShmStats::fallbacks`] counts
//! it. Whether SHM is used at all is the session's `transport/shared_memory/enabled` (see
//! [`crate::BusArgs::shm`]); receivers on another host, or with SHM off, get the bytes over the
//! link, which Zenoh does on its own.

use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::Result;
use prost::Message;
use zenoh::bytes::ZBytes;
use zenoh::shm::{GarbageCollect, PosixShmProviderBackend, ShmProvider, ShmProviderBuilder};
use zenoh::Wait;

/// The pool a frame publisher gets by default: 40 two-camera 360² frames.
pub const DEFAULT_POOL_BYTES: usize = 32 << 20;

/// How a pool has been used, for a node's health report.
#[derive(Debug, Default)]
pub struct ShmStats {
    written: AtomicU64,
    fallbacks: AtomicU64,
}

impl ShmStats {
    /// Messages encoded into the pool.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Messages sent the network way because the pool had no room for them.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks.load(Ordering::Relaxed)
    }
}

/// One publishing node's shared-memory pool (a POSIX segment of `bytes`).
pub struct ShmPool {
    provider: ShmProvider<PosixShmProviderBackend>,
    bytes: usize,
    stats: ShmStats,
}

impl ShmPool {
    pub fn new(bytes: usize) -> Result<Self> {
        // Segments of processes that died without closing (a node killed by SIGKILL) stay in
        // /dev/shm until someone removes them; this removes those nobody holds any more.
        zenoh::shm::cleanup_orphaned_shm_segments();
        let provider = ShmProviderBuilder::default_backend(bytes)
            .wait()
            .map_err(|err| {
                anyhow::anyhow!("cannot create a {bytes}-byte shared-memory pool: {err}")
            })?;
        Ok(Self {
            provider,
            bytes,
            stats: ShmStats::default(),
        })
    }

    /// `message` encoded into a buffer of this pool, or into a plain vector (counted as a
    /// fallback) when the pool has no room for it even after collecting the buffers receivers
    /// have let go of.
    pub fn encode<M: Message>(&self, message: &M) -> ZBytes {
        let len = message.encoded_len();
        if len == 0 {
            return ZBytes::new();
        }
        match self
            .provider
            .alloc(len)
            .with_policy::<GarbageCollect>()
            .wait()
        {
            Ok(mut buffer) => {
                let mut target: &mut [u8] = &mut buffer;
                // Cannot fail: the buffer holds exactly `encoded_len` bytes.
                message
                    .encode(&mut target)
                    .expect("a buffer of encoded_len bytes holds the message");
                self.stats.written.fetch_add(1, Ordering::Relaxed);
                buffer.into()
            }
            Err(err) => {
                let fallbacks = self.stats.fallbacks.fetch_add(1, Ordering::Relaxed) + 1;
                // Logged at the first and then every 100th: a full pool stays full for a while.
                if fallbacks == 1 || fallbacks % 100 == 0 {
                    tracing::warn!(
                        message_bytes = len,
                        pool_bytes = self.bytes,
                        fallbacks,
                        "shared-memory pool has no room ({err:?}); sending over the network path"
                    );
                }
                message.encode_to_vec().into()
            }
        }
    }

    pub fn stats(&self) -> &ShmStats {
        &self.stats
    }

    pub fn bytes(&self) -> usize {
        self.bytes
    }
}

/// For a health report's settings: `shm` on or off, and with a pool the messages written into
/// it (`shm_written`) and those that went the network way because it was full (`shm_fallbacks`).
pub fn health_settings(pool: Option<&ShmPool>) -> Vec<(String, String)> {
    let Some(pool) = pool else {
        return vec![("shm".to_owned(), "off".to_owned())];
    };
    vec![
        ("shm".to_owned(), "on".to_owned()),
        ("shm_written".to_owned(), pool.stats().written().to_string()),
        (
            "shm_fallbacks".to_owned(),
            pool.stats().fallbacks().to_string(),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{Encoding, Frame, Image};
    use crate::{Limits, WireMessage};

    fn frame(side: u32) -> Frame {
        Frame {
            episode: 3,
            step: 9,
            images: vec![Image {
                camera: "corner2".into(),
                width: side,
                height: side,
                encoding: Encoding::Rgb8 as i32,
                data: (0..side * side * 3).map(|i| (i % 253) as u8).collect(),
            }],
            ..Frame::default()
        }
    }

    #[test]
    fn a_message_written_into_the_pool_decodes_to_itself() {
        let pool = ShmPool::new(1 << 20).unwrap();
        let sent = frame(64);
        let payload = pool.encode(&sent);
        assert!(
            payload.as_shm().is_some(),
            "the payload should live in the pool"
        );
        let received = Frame::decode_checked(&payload.to_bytes(), &Limits::default()).unwrap();
        assert_eq!(received, sent);
        assert_eq!((pool.stats().written(), pool.stats().fallbacks()), (1, 0));
    }

    #[test]
    fn a_full_pool_falls_back_to_a_plain_buffer_and_counts_it() {
        let pool = ShmPool::new(64 << 10).unwrap();
        let sent = frame(200); // 120 kB: larger than the whole pool
        let payload = pool.encode(&sent);
        assert!(payload.as_shm().is_none());
        let received = Frame::decode_checked(&payload.to_bytes(), &Limits::default()).unwrap();
        assert_eq!(received, sent);
        assert_eq!((pool.stats().written(), pool.stats().fallbacks()), (0, 1));
    }

    #[test]
    fn buffers_return_to_the_pool_when_their_receivers_drop_them() {
        let pool = ShmPool::new(256 << 10).unwrap();
        let sent = frame(100); // 30 kB: eight fit at most
        let held: Vec<ZBytes> = (0..20).map(|_| pool.encode(&sent)).collect();
        let in_pool = held.iter().filter(|p| p.as_shm().is_some()).count();
        assert!(
            (1..20).contains(&in_pool),
            "{in_pool} of 20 in a pool for ~8"
        );
        assert_eq!(pool.stats().fallbacks(), (20 - in_pool) as u64);
        drop(held);
        for _ in 0..20 {
            assert!(
                pool.encode(&sent).as_shm().is_some(),
                "freed buffers are reused"
            );
        }
    }
}

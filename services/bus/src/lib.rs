//! The bus every pipeline node stands on.
//!
//! The pipeline is a chain of Zenoh publishers and subscribers:
//! `robot/cam/raw` → corrupt-node → `robot/cam/corrupted` → crt-node → `robot/cam/restored` →
//! VLA node → `robot/action` → sim bridge. This crate holds what they share:
//!
//! - [`wire`]: the protobuf types generated from `protos/crt/v1/messages.proto`, and the clock
//!   the hops are stamped with;
//! - [`keys`]: the key expressions (frames and actions published, health and config queried);
//! - [`config`]: how a node opens its session (embedded loopback peer by default);
//! - [`validate`]: decoding with limits, so a hostile payload is a counted rejection, not a crash;
//! - [`subscriber`]: a latest-only subscriber (sensor-data semantics: keep the newest, count drops);
//! - [`publisher`]: a publisher that appends this node's hop before it sends;
//! - [`shm`]: a publisher's shared-memory pool, for nodes on one host (frames written once);
//! - [`query`]: asking a node's queryable, retried until discovery has carried it to us;
//! - [`health`]: the one health report (`crt.v1.NodeHealth`) every node serves, and reading it;
//! - [`shutdown`] and [`logging`]: SIGINT/SIGTERM handling and `tracing` set-up.

pub mod config;
pub mod fuzz;
pub mod health;
pub mod keys;
pub mod logging;
pub mod publisher;
pub mod query;
pub mod shm;
pub mod shutdown;
pub mod subscriber;
pub mod validate;
pub mod wire;

pub use config::{BusArgs, LoopbackRole};
pub use publisher::HopPublisher;
pub use shm::ShmPool;
pub use subscriber::{LatestSubscriber, Received, SubscriberStats};
pub use validate::{Limits, Rejection, WireMessage};

/// Loopback sessions for this crate's own tests, each on a fresh port (an isolated bus).
#[cfg(test)]
mod test_sessions {
    pub async fn one() -> zenoh::Session {
        crate::logging::init();
        let port = crate::config::free_loopback_port().expect("a free loopback port");
        crate::BusArgs::loopback(port)
            .open()
            .await
            .expect("a loopback session")
    }

    /// Two sessions on one bus: the first takes the rendezvous, the second joins it.
    pub async fn two() -> (zenoh::Session, zenoh::Session) {
        crate::logging::init();
        let bus =
            crate::BusArgs::loopback(crate::config::free_loopback_port().expect("a free port"));
        let first = bus.open().await.expect("a loopback session");
        let second = bus.open().await.expect("a second loopback session");
        (first, second)
    }
}

//! corrupt-node: the pipeline's deliberate damage.
//!
//! It subscribes `robot/cam/raw`, corrupts every image of each frame with the configured spec
//! (the `crt-corruption` engine, draws keyed by seed, episode, step and camera), records the
//! spec and seed in `frame.corruption`, appends its hop and publishes `robot/cam/corrupted`.
//!
//! The spec can change while it runs: a Zenoh query on `robot/config/corrupt` carrying a
//! `crt.v1.CorruptionConfig` sets spec and seed and is answered with the now-current config;
//! an invalid one is answered with an error saying why, and the old config stays. A query
//! without a payload just reports the current config. See [`control`].
//!
//! Its health, a `crt.v1.NodeHealth`, answers on `robot/health/corrupt-node`: frames in,
//! accepted, rejected by kind, dropped, published and failed; the spec in force; the seed and
//! how many config changes it took and refused. See [`Node::report`].
//!
//! - [`cli`]: the command line;
//! - [`control`]: the runtime-config protocol (pure: decoding, validation, replies);
//! - [`corrupt`]: what happens to one frame;
//! - [`node`]: the loop that ties the subscriber, the queryables and the publisher together.

pub mod cli;
pub mod control;
pub mod corrupt;
pub mod node;

pub use cli::Cli;
pub use control::Active;
pub use node::{Node, NodeStats};

/// This node's name in the hops it stamps and in its health key, `robot/health/corrupt-node`.
pub const NODE_NAME: &str = "corrupt-node";
/// The `program` of its health report.
pub const PROGRAM: &str = "corrupt-node";

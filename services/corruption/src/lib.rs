//! Seeded, replayable image corruptions for robot cameras.
//!
//! The CRT paper evaluates policies on camera streams corrupted on purpose and trains its
//! restorer on (corrupted, clean) pairs. Both come from this crate, so the restorer trains on
//! exactly what the live node emits:
//!
//! - [`spec`]: the grammar naming a corruption list (`gaussian-noise:0.2,water-drops`): the
//!   text, its parameter checks and errors; it depends on `corruptions`, never the reverse;
//! - [`corruptions`]: one module per corruption, each working in place on an RGB8 buffer and
//!   declaring its defaults, ranges and whether it draws per episode, per step or never;
//! - [`rng`]: counter-based draws from (seed, episode, step, camera), so any frame can be
//!   replayed bit for bit, lens artifacts stay put for an episode and noise does not;
//! - [`frame`]: the checked RGB8 view the corruptions work on;
//! - [`engine`]: the spec, the seed and the state kept between frames (frame freeze).
//!
//! ```
//! use crt_corruption::{Engine, FrameId};
//!
//! let spec = "gaussian-noise:0.2,water-drops".parse().unwrap();
//! let mut engine = Engine::new(spec, 42);
//! let mut pixels = vec![128u8; 64 * 48 * 3];
//! engine
//!     .apply("agentview", FrameId { episode: 0, step: 0 }, 64, 48, &mut pixels)
//!     .unwrap();
//! assert!(pixels.iter().any(|&v| v != 128));
//! ```
//!
//! The crate has no network dependency: `corrupt-node` puts it on the bus, `crt-corrupt` on
//! files.

pub mod corruptions;
pub mod engine;
pub mod frame;
pub mod rng;
pub mod spec;

pub use corruptions::{Corruption, Extended, Paper, Severity};
pub use engine::{Engine, EngineError, FrameId};
pub use frame::{GeometryError, Rgb8};
pub use spec::{Spec, SpecError};

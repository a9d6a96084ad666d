//! Structured logs through `tracing`, filtered by `RUST_LOG`.
//!
//! The default is `info` for the pipeline's own crates and `warn` for Zenoh's (every `zenoh*`
//! target): at `info` Zenoh reports each link, scout and session it opens, and in a test run of
//! a dozen loopback sessions those lines bury the one that says what went wrong. `RUST_LOG`
//! replaces the default as a whole (e.g. `RUST_LOG=info` brings Zenoh's lines back).

use tracing_subscriber::EnvFilter;

/// The filter used when `RUST_LOG` is unset or unparsable.
pub const DEFAULT_FILTER: &str = "info,zenoh=warn";

/// Installs the global subscriber. Safe to call more than once (later calls do nothing), which
/// tests rely on.
pub fn init() {
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(DEFAULT_FILTER));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(true)
        .with_writer(std::io::stderr)
        .try_init();
}

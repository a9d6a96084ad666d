//! How a node opens its Zenoh session.
//!
//! The default is an embedded loopback peer (`deploy/zenoh/loopback-*.json5`): no router, no
//! multicast, nothing but `127.0.0.1`. The first node on the machine finds the rendezvous port
//! free and holds it ([`LoopbackRole::Rendezvous`]); every later one listens on an ephemeral port
//! and connects to it ([`LoopbackRole::Joiner`]); gossip then links every pair directly. A
//! deployment replaces all of this with `--zenoh-config FILE.json5`, or moves the endpoints with
//! `--listen`/`--connect`.

use std::net::{Ipv4Addr, TcpListener};
use std::path::PathBuf;

use anyhow::{Context, Result};

/// The rendezvous port of the loopback default (Zenoh's usual port).
pub const DEFAULT_PORT: u16 = 7447;

/// The transport's cap on one message, in bytes, in the loopback default and every shipped
/// config: the same as the decode limit [`crate::Limits::max_payload_bytes`], so an oversized
/// frame is refused by the transport before it is reassembled in memory.
pub const MAX_MESSAGE_SIZE: usize = 64 << 20;

/// Where a Zenoh config turns shared memory on or off.
pub const SHM_ENABLED: &str = "transport/shared_memory/enabled";

/// Which form of the loopback default a node runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopbackRole {
    /// Listens on the rendezvous port (and an ephemeral one); connects to nobody.
    Rendezvous,
    /// Listens on an ephemeral port; connects to the rendezvous port.
    Joiner,
}

/// Session options shared by every node's command line (`#[command(flatten)]` them).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BusArgs {
    /// Zenoh config file (json5) that replaces the loopback default, e.g. a file from `deploy/zenoh/`.
    #[arg(long, env = "CRT_ZENOH_CONFIG", value_name = "FILE.json5")]
    pub zenoh_config: Option<PathBuf>,

    /// Rendezvous port of the loopback default.
    #[arg(long, env = "CRT_ZENOH_PORT", value_name = "PORT")]
    pub zenoh_port: Option<u16>,

    /// Endpoints to listen on instead (e.g. tcp/127.0.0.1:7447); repeat or comma-separate.
    #[arg(
        long,
        env = "CRT_ZENOH_LISTEN",
        value_delimiter = ',',
        value_name = "ENDPOINT"
    )]
    pub listen: Vec<String>,

    /// Endpoints to connect to instead; repeat or comma-separate.
    #[arg(
        long,
        env = "CRT_ZENOH_CONNECT",
        value_delimiter = ',',
        value_name = "ENDPOINT"
    )]
    pub connect: Vec<String>,

    /// Shared memory with nodes on this host: `on` or `off`; unset, what the config says (on in
    /// the loopback default, off in the deploy files, which span hosts).
    #[arg(long, env = "CRT_ZENOH_SHM", value_name = "on|off")]
    pub shm: Option<Switch>,

    /// Size of a frame publisher's shared-memory pool, in MiB (when shared memory is on;
    /// default 32).
    #[arg(long, env = "CRT_ZENOH_SHM_POOL_MB", value_name = "MIB")]
    pub shm_pool_mb: Option<usize>,
}

/// A yes/no command-line switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Switch {
    On,
    Off,
}

impl BusArgs {
    /// The loopback default on `port`, nothing overridden.
    pub fn loopback(port: u16) -> Self {
        Self {
            zenoh_port: Some(port),
            ..Self::default()
        }
    }

    fn port(&self) -> u16 {
        self.zenoh_port.unwrap_or(DEFAULT_PORT)
    }

    fn is_loopback_default(&self) -> bool {
        self.zenoh_config.is_none() && self.listen.is_empty() && self.connect.is_empty()
    }

    /// The config these options describe for a node in `role` (the role matters only for the
    /// loopback default; a config file or explicit endpoints are taken as they are).
    pub fn zenoh_config(&self, role: LoopbackRole) -> Result<zenoh::Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|err| {
                anyhow::anyhow!("cannot load Zenoh config {}: {err}", path.display())
            })?,
            None => loopback_config(self.port(), role)?,
        };
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        if let Some(shm) = self.shm {
            let enabled = if shm == Switch::On { "true" } else { "false" };
            insert(&mut config, SHM_ENABLED, enabled)?;
        }
        Ok(config)
    }

    /// Whether the session these options describe offers shared memory to its peers.
    pub fn shm_enabled(&self) -> Result<bool> {
        let config = self.zenoh_config(LoopbackRole::Joiner)?;
        Ok(config
            .get_json(SHM_ENABLED)
            .is_ok_and(|value| value == "true"))
    }

    /// The shared-memory pool a node that publishes frames encodes them into, when shared memory
    /// is on (`None` when it is off, or when the host cannot give the pool its memory). Logged,
    /// so a node's log says which path its frames take.
    pub fn frame_pool(&self) -> Result<Option<std::sync::Arc<crate::ShmPool>>> {
        if !self.shm_enabled()? {
            tracing::info!("shared memory off: frames go over the network path");
            return Ok(None);
        }
        let bytes = self
            .shm_pool_mb
            .map_or(crate::shm::DEFAULT_POOL_BYTES, |mib| mib << 20);
        match crate::ShmPool::new(bytes) {
            Ok(pool) => {
                tracing::info!(
                    pool_mib = bytes >> 20,
                    "shared memory on: frames written into a pool for receivers on this host"
                );
                Ok(Some(std::sync::Arc::new(pool)))
            }
            // A host whose /dev/shm is too small (a container's 64 MiB default, say) still runs
            // the pipeline, over the network path.
            Err(err) => {
                tracing::warn!("{err:#}; frames go over the network path");
                Ok(None)
            }
        }
    }

    /// Opens the session these options describe. On the loopback default, takes the rendezvous
    /// port when it is free and joins otherwise, including when another node wins a race for it.
    pub async fn open(&self) -> Result<zenoh::Session> {
        if !self.is_loopback_default() {
            return open(self.zenoh_config(LoopbackRole::Joiner)?).await;
        }
        if port_is_free(self.port()) {
            match open(self.zenoh_config(LoopbackRole::Rendezvous)?).await {
                Ok(session) => {
                    tracing::debug!(port = self.port(), "holding the loopback rendezvous");
                    return Ok(session);
                }
                Err(err) => tracing::debug!("rendezvous taken meanwhile, joining: {err:#}"),
            }
        }
        open(self.zenoh_config(LoopbackRole::Joiner)?).await
    }
}

async fn open(config: zenoh::Config) -> Result<zenoh::Session> {
    zenoh::open(config)
        .await
        .map_err(|err| anyhow::anyhow!("cannot open Zenoh session: {err}"))
}

/// A loopback port nobody listens on right now: a rendezvous for an isolated bus (tests, side by
/// side evaluations). The port is released before it is returned, so another process could take
/// it first; on one machine's loopback that race is rare, and `open` then joins instead.
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?
        .local_addr()?
        .port())
}

fn port_is_free(port: u16) -> bool {
    TcpListener::bind((Ipv4Addr::LOCALHOST, port)).is_ok()
}

/// The loopback default (see `deploy/zenoh/loopback-{rendezvous,joiner}.json5`, which a test
/// keeps equal).
pub fn loopback_config(port: u16, role: LoopbackRole) -> Result<zenoh::Config> {
    let rendezvous = format!("tcp/127.0.0.1:{port}");
    let (listen, connect) = match role {
        LoopbackRole::Rendezvous => (
            format!(r#""{rendezvous}", "tcp/127.0.0.1:0""#),
            String::new(),
        ),
        LoopbackRole::Joiner => (
            r#""tcp/127.0.0.1:0""#.to_owned(),
            format!(r#""{rendezvous}""#),
        ),
    };
    let json5 = format!(
        r#"{{
            mode: "peer",
            // A listener that cannot bind fails `open`: that is how a node learns it lost the
            // race for the rendezvous.
            listen: {{ endpoints: [{listen}], exit_on_failure: true }},
            connect: {{
                endpoints: [{connect}],
                retry: {{ period_init_ms: 100, period_max_ms: 500, period_increase_factor: 1.5 }},
            }},
            scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: true }} }},
            // The transport's frame-size cap (zenoh's default is 1 GiB): a larger message is
            // dropped on receipt before reassembly. Equal to Limits::max_payload_bytes.
            // Shared memory with the other nodes of this host (zenoh probes each peer for it
            // and falls back to TCP where the probe fails). `--shm off` turns it off.
            transport: {{
                link: {{ rx: {{ max_message_size: {MAX_MESSAGE_SIZE} }} }},
                shared_memory: {{ enabled: true }},
            }},
        }}"#
    );
    zenoh::Config::from_json5(&json5)
        .map_err(|err| anyhow::anyhow!("built-in loopback config is invalid: {err}"))
}

fn insert(config: &mut zenoh::Config, key: &str, value: &str) -> Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|err| anyhow::anyhow!("{err}"))
        .with_context(|| format!("invalid value for {key}: {value}"))
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|item| format!("{item:?}")).collect();
    format!("[{}]", quoted.join(","))
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEYS: &[&str] = &[
        "mode",
        "listen/endpoints",
        "listen/exit_on_failure",
        "connect/endpoints",
        "connect/retry",
        "scouting/multicast/enabled",
        "scouting/gossip/enabled",
        "transport/link/rx/max_message_size",
        SHM_ENABLED,
    ];

    #[test]
    fn built_in_defaults_match_the_deploy_files() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/zenoh");
        for (role, file) in [
            (LoopbackRole::Rendezvous, "loopback-rendezvous.json5"),
            (LoopbackRole::Joiner, "loopback-joiner.json5"),
        ] {
            let shipped =
                zenoh::Config::from_file(format!("{dir}/{file}")).expect("deploy file parses");
            let built = loopback_config(DEFAULT_PORT, role).unwrap();
            for key in KEYS {
                assert_eq!(
                    built.get_json(key).unwrap(),
                    shipped.get_json(key).unwrap(),
                    "{key} differs between loopback_config({role:?}) and {file}"
                );
            }
        }
    }

    #[test]
    fn default_never_leaves_loopback() {
        for role in [LoopbackRole::Rendezvous, LoopbackRole::Joiner] {
            let config = BusArgs::default().zenoh_config(role).unwrap();
            for key in ["listen/endpoints", "connect/endpoints"] {
                let endpoints = config.get_json(key).unwrap();
                let listed: Vec<String> = serde_json::from_str(&endpoints).unwrap();
                assert!(
                    listed.iter().all(|e| e.starts_with("tcp/127.0.0.1:")),
                    "{key}: {endpoints}"
                );
            }
            assert_eq!(
                config.get_json("scouting/multicast/enabled").unwrap(),
                "false"
            );
        }
    }

    #[test]
    fn the_transport_caps_messages_at_the_decode_limit() {
        assert_eq!(MAX_MESSAGE_SIZE, crate::Limits::default().max_payload_bytes);
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/zenoh");
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|ext| ext == "json5") {
                let config = zenoh::Config::from_file(&path).unwrap();
                assert_eq!(
                    config
                        .get_json("transport/link/rx/max_message_size")
                        .unwrap(),
                    MAX_MESSAGE_SIZE.to_string(),
                    "{} does not cap messages",
                    path.display()
                );
            }
        }
    }

    #[test]
    fn shared_memory_is_on_in_the_loopback_default_and_off_in_configs_that_span_hosts() {
        assert!(BusArgs::loopback(9100).shm_enabled().unwrap());
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/zenoh");
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if name.ends_with(".json5") && !name.starts_with("loopback-") {
                let args = BusArgs {
                    zenoh_config: Some(path.clone()),
                    ..BusArgs::default()
                };
                assert!(
                    !args.shm_enabled().unwrap(),
                    "{name} turns shared memory on"
                );
                let forced = BusArgs {
                    shm: Some(Switch::On),
                    ..args
                };
                assert!(
                    forced.shm_enabled().unwrap(),
                    "--shm on does not reach {name}"
                );
            }
        }
    }

    #[test]
    fn the_rendezvous_never_connects_to_itself() {
        let rendezvous = loopback_config(9100, LoopbackRole::Rendezvous).unwrap();
        assert_eq!(rendezvous.get_json("connect/endpoints").unwrap(), "[]");
        let joiner = loopback_config(9100, LoopbackRole::Joiner).unwrap();
        assert_eq!(
            joiner.get_json("connect/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:9100"]"#
        );
    }

    #[test]
    fn cli_endpoints_replace_the_default_ones() {
        let args = BusArgs {
            listen: vec!["tcp/127.0.0.1:9001".into()],
            connect: vec!["tcp/127.0.0.1:9002".into(), "tcp/127.0.0.1:9003".into()],
            ..BusArgs::default()
        };
        let config = args.zenoh_config(LoopbackRole::Joiner).unwrap();
        assert_eq!(
            config.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:9001"]"#
        );
        assert_eq!(
            config.get_json("connect/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:9002","tcp/127.0.0.1:9003"]"#
        );
    }

    #[test]
    fn a_missing_config_file_is_a_clear_error() {
        let args = BusArgs {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..BusArgs::default()
        };
        let err = args
            .zenoh_config(LoopbackRole::Joiner)
            .unwrap_err()
            .to_string();
        assert!(err.contains("/nonexistent/zenoh.json5"), "{err}");
    }

    #[test]
    fn every_shipped_deploy_config_parses() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/zenoh");
        let mut seen = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|ext| ext == "json5") {
                zenoh::Config::from_file(&path)
                    .unwrap_or_else(|err| panic!("{} does not parse: {err}", path.display()));
                seen += 1;
            }
        }
        assert!(
            seen >= 3,
            "expected the loopback, client and router configs in {dir}"
        );
    }
}

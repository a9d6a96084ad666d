//! How a node opens its Zenoh session.
//!
//! The default is the embedded loopback peer of `deploy/zenoh/loopback-peer.json5`: no router,
//! no multicast, nothing but `127.0.0.1`. A deployment replaces it wholesale with
//! `--zenoh-config FILE.json5`, or keeps it and moves the endpoints with `--listen`/`--connect`.

use std::path::PathBuf;

use anyhow::{Context, Result};

/// The rendezvous port of the loopback default (Zenoh's usual port).
pub const DEFAULT_PORT: u16 = 7447;

/// Session options shared by every node's command line (`#[command(flatten)]` them).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BusArgs {
    /// Zenoh config file (json5) that replaces the loopback default, e.g. a file from `deploy/zenoh/`.
    #[arg(long, env = "CRT_ZENOH_CONFIG", value_name = "FILE.json5")]
    pub zenoh_config: Option<PathBuf>,

    /// Rendezvous port of the loopback default: listened on if free, always connected to.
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
}

impl BusArgs {
    /// The loopback default on `port`, nothing overridden.
    pub fn loopback(port: u16) -> Self {
        Self {
            zenoh_port: Some(port),
            ..Self::default()
        }
    }

    /// Builds the Zenoh config these options describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|err| {
                anyhow::anyhow!("cannot load Zenoh config {}: {err}", path.display())
            })?,
            None => loopback_config(self.zenoh_port.unwrap_or(DEFAULT_PORT))?,
        };
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        Ok(config)
    }

    /// Opens the session these options describe.
    pub async fn open(&self) -> Result<zenoh::Session> {
        let config = self.zenoh_config()?;
        zenoh::open(config)
            .await
            .map_err(|err| anyhow::anyhow!("cannot open Zenoh session: {err}"))
    }
}

/// The embedded loopback peer (see `deploy/zenoh/loopback-peer.json5`, which a test keeps equal).
pub fn loopback_config(port: u16) -> Result<zenoh::Config> {
    let rendezvous = format!("tcp/127.0.0.1:{port}");
    let json5 = format!(
        r#"{{
            mode: "peer",
            listen: {{ endpoints: ["{rendezvous}", "tcp/127.0.0.1:0"], exit_on_failure: false }},
            connect: {{
                endpoints: ["{rendezvous}"],
                retry: {{ period_init_ms: 100, period_max_ms: 500, period_increase_factor: 1.5 }},
            }},
            scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: true }} }},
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
    ];

    #[test]
    fn built_in_default_matches_the_deploy_file() {
        let file = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/zenoh/loopback-peer.json5"
        );
        let shipped = zenoh::Config::from_file(file).expect("deploy file parses");
        let built = loopback_config(DEFAULT_PORT).unwrap();
        for key in KEYS {
            assert_eq!(
                built.get_json(key).unwrap(),
                shipped.get_json(key).unwrap(),
                "{key} differs between loopback_config() and {file}"
            );
        }
    }

    #[test]
    fn default_never_leaves_loopback() {
        let config = BusArgs::default().zenoh_config().unwrap();
        for key in ["listen/endpoints", "connect/endpoints"] {
            let endpoints = config.get_json(key).unwrap();
            assert!(endpoints.contains("127.0.0.1"), "{key}: {endpoints}");
            assert!(!endpoints.contains("0.0.0.0"), "{key}: {endpoints}");
        }
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
    }

    #[test]
    fn cli_endpoints_replace_the_default_ones() {
        let args = BusArgs {
            listen: vec!["tcp/127.0.0.1:9001".into()],
            connect: vec!["tcp/127.0.0.1:9002".into(), "tcp/127.0.0.1:9003".into()],
            ..BusArgs::default()
        };
        let config = args.zenoh_config().unwrap();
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
        let err = args.zenoh_config().unwrap_err().to_string();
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

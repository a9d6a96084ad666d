//! `crt-health` as a process against a real corrupt-node (started in this test's process) on a
//! loopback bus of its own.

use std::process::{Command, Output};
use std::time::Duration;

use corrupt_node::{Active, Node, NODE_NAME};
use crt_bus::wire::{Encoding, Frame, Image};
use crt_bus::{keys, BusArgs, HopPublisher};
use prost::Message;
use tokio::sync::oneshot;

const TIMEOUT: Duration = Duration::from_secs(20);

/// A corrupt-node serving on its own loopback port, stopped when dropped.
struct RunningNode {
    port: u16,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
    session: zenoh::Session,
}

impl RunningNode {
    async fn start(spec: &str, seed: u64) -> Self {
        crt_bus::logging::init();
        let port = crt_bus::config::free_loopback_port().expect("a free loopback port");
        let session = BusArgs::loopback(port).open().await.unwrap();
        let settings = Active {
            spec: spec.parse().unwrap(),
            seed,
        };
        let node = Node::declare(&session, settings).await.unwrap();
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(node.run(async {
            let _ = stopped.await;
        }));
        Self {
            port,
            stop: Some(stop),
            task,
            session,
        }
    }

    async fn stop(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        let stopped = tokio::time::timeout(TIMEOUT, &mut self.task).await;
        stopped.expect("node did not stop").unwrap().unwrap();
    }
}

/// Runs crt-health on `port` with `args`, off the async workers (it blocks until it exits).
async fn crt_health(port: u16, args: &[&str]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_crt-health"));
    command.args(["--zenoh-port", &port.to_string()]).args(args);
    tokio::task::spawn_blocking(move || command.output().expect("crt-health runs"))
        .await
        .unwrap()
}

/// Each stdout line as JSON; the failure message shows what the tool said.
fn json_lines(output: &Output) -> Vec<serde_json::Value> {
    let stdout = String::from_utf8_lossy(&output.stdout);
    stdout
        .lines()
        .map(|line| {
            serde_json::from_str(line).unwrap_or_else(|err| {
                panic!(
                    "not a JSON line ({err}): {line:?}; stderr:\n{}",
                    String::from_utf8_lossy(&output.stderr)
                )
            })
        })
        .collect()
}

fn short_frame() -> Vec<u8> {
    Frame {
        images: vec![Image {
            camera: "agentview".into(),
            width: 4,
            height: 4,
            encoding: Encoding::Rgb8 as i32,
            data: vec![0; 4 * 4 * 3 - 1].into(),
        }],
        ..Frame::default()
    }
    .encode_to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_named_node_s_health_is_one_json_line_with_its_counters() {
    let node = RunningNode::start("horizontal-lines:0.5", 3).await;
    // A hostile frame first, so there is a counter to see; counted once the node's own health
    // says so (asked in-process, until it does).
    let source = HopPublisher::declare(&node.session, keys::CAM_RAW, "test-sim")
        .await
        .unwrap();
    assert!(source.wait_for_subscriber(TIMEOUT).await.unwrap());
    source.publish_raw(short_frame()).await.unwrap();
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        let health = crt_bus::health::read(&node.session, NODE_NAME, TIMEOUT)
            .await
            .unwrap();
        if health.messages.as_ref().is_some_and(|m| m.rejected == 1) {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the short frame was never counted: {health:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    let output = crt_health(node.port, &[NODE_NAME]).await;
    assert!(
        output.status.success(),
        "crt-health failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let lines = json_lines(&output);
    assert_eq!(lines.len(), 1, "{lines:?}");
    let health = &lines[0];
    assert_eq!(health["node"], "corrupt-node", "{health}");
    assert_eq!(health["program"], "corrupt-node", "{health}");
    assert_eq!(health["pid"], std::process::id(), "{health}");
    assert_eq!(health["inputs"], serde_json::json!([keys::CAM_RAW]));
    assert_eq!(health["outputs"], serde_json::json!([keys::CAM_CORRUPTED]));
    assert_eq!(health["messages"]["rejected"], 1, "{health}");
    assert_eq!(
        health["messages"]["rejected_by_kind"],
        serde_json::json!({ "size_mismatch": 1 })
    );
    assert_eq!(health["messages"]["out"], 0, "{health}");
    assert_eq!(
        health["components"],
        serde_json::json!([{ "role": "corruption", "id": "horizontal-lines:0.5", "sha256": "", "path": "" }])
    );
    assert_eq!(health["settings"]["seed"], "3", "{health}");
    node.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_no_name_every_node_on_the_bus_answers() {
    let node = RunningNode::start("none", 0).await;
    let output = crt_health(node.port, &[]).await;
    assert!(
        output.status.success(),
        "crt-health failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let nodes: Vec<serde_json::Value> = json_lines(&output)
        .into_iter()
        .map(|health| health["node"].clone())
        .collect();
    assert_eq!(nodes, [serde_json::json!("corrupt-node")]);
    node.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_that_never_answers_is_an_error_naming_its_key() {
    let node = RunningNode::start("none", 0).await;
    let output = crt_health(node.port, &["nobody", "--patience-s", "0.5"]).await;
    assert!(!output.status.success(), "crt-health found nobody");
    assert!(output.stdout.is_empty());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("no reply on robot/health/nobody after"),
        "{stderr}"
    );
    node.stop().await;
}

//! corrupt-node on a real loopback Zenoh session: a test session plays the sim bridge (raw
//! frames in), the restorer (corrupted frames out) and the controller (config queries).

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use corrupt_node::{Active, Node, NodeStats, NODE_NAME};
use crt_bus::health::{self, Component, MessageCounters, NodeHealth};
use crt_bus::wire::pb::CorruptionConfig;
use crt_bus::wire::{Encoding, Frame, Image};
use crt_bus::{keys, BusArgs, HopPublisher, LatestSubscriber, Limits, SubscriberStats};
use crt_corruption::{Engine, FrameId};
use prost::Message;
use tokio::sync::oneshot;

const TIMEOUT: Duration = Duration::from_secs(10);
const W: u32 = 32;
const H: u32 = 24;

fn free_port() -> u16 {
    crt_bus::config::free_loopback_port().expect("a free loopback port")
}

fn clean_pixels() -> Vec<u8> {
    (0..W * H * 3).map(|i| 30 + (i % 199) as u8).collect()
}

fn frame(step: u64) -> Frame {
    Frame {
        episode: 4,
        step,
        seed: 1,
        images: vec![Image {
            camera: "agentview".into(),
            width: W,
            height: H,
            encoding: Encoding::Rgb8 as i32,
            data: clean_pixels().into(),
        }],
        state: vec![0.1, 0.2],
        instruction: "pick up the block".into(),
        task: "libero_10/0".into(),
        ..Frame::default()
    }
}

fn black_rows(image: &Image) -> usize {
    image
        .data
        .chunks_exact(W as usize * 3)
        .filter(|row| row.iter().all(|&v| v == 0))
        .count()
}

/// A running node and the test's side of the bus.
struct Harness {
    stop: Option<oneshot::Sender<()>>,
    node: tokio::task::JoinHandle<anyhow::Result<()>>,
    raw_stats: Arc<SubscriberStats>,
    node_stats: Arc<NodeStats>,
    source: HopPublisher,
    sink: LatestSubscriber<Frame>,
    test_session: zenoh::Session,
    _node_session: zenoh::Session,
}

impl Harness {
    async fn start(spec: &str, seed: u64) -> Self {
        crt_bus::logging::init();
        let bus = BusArgs::loopback(free_port());
        let node_session = bus.open().await.unwrap();
        let test_session = bus.open().await.unwrap();
        let sink = LatestSubscriber::<Frame>::declare(
            &test_session,
            keys::CAM_CORRUPTED,
            Limits::default(),
        )
        .await
        .unwrap();
        let source = HopPublisher::declare(&test_session, keys::CAM_RAW, "test-sim")
            .await
            .unwrap();
        let settings = Active {
            spec: spec.parse().unwrap(),
            seed,
        };
        let node = Node::declare(&node_session, settings).await.unwrap();
        let (raw_stats, node_stats) = (node.subscriber_stats(), node.stats());
        let (stop, stopped) = oneshot::channel::<()>();
        let node = tokio::spawn(node.run(async {
            let _ = stopped.await;
        }));
        assert!(
            source.wait_for_subscriber(TIMEOUT).await.unwrap(),
            "corrupt-node's subscriber never appeared"
        );
        Self {
            stop: Some(stop),
            node,
            raw_stats,
            node_stats,
            source,
            sink,
            test_session,
            _node_session: node_session,
        }
    }

    /// Sends `frame` and returns the node's output for it. Until discovery has carried the
    /// sink's subscription to the node, an output can be lost, so this resends (same frame,
    /// so the same output) until one arrives; a late duplicate of an earlier step is skipped.
    async fn exchange(&self, frame: &Frame) -> Frame {
        let deadline = tokio::time::Instant::now() + TIMEOUT;
        loop {
            self.source.publish(&mut frame.clone(), 0).await.unwrap();
            let resend_at = tokio::time::Instant::now() + Duration::from_millis(500);
            while let Ok(received) = tokio::time::timeout_at(resend_at, self.sink.recv()).await {
                if received.message.step == frame.step {
                    return received.message;
                }
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "no corrupted frame came out"
            );
        }
    }

    /// Queries robot/config/corrupt; Ok is the reply's config, Err the reply_err's text.
    async fn query(&self, config: Option<CorruptionConfig>) -> Result<CorruptionConfig, String> {
        let payload = config.map(|config| config.encode_to_vec());
        let answer = crt_bus::query::ask(
            &self.test_session,
            keys::CONFIG_CORRUPT,
            payload.as_deref(),
            TIMEOUT,
        )
        .await
        .unwrap_or_else(|err| panic!("corrupt-node's config queryable: {err}"));
        answer.map(|bytes| {
            CorruptionConfig::decode(bytes.as_slice()).expect("the reply is a CorruptionConfig")
        })
    }

    /// The node's health report, asked until its queryable is reachable.
    async fn health(&self) -> NodeHealth {
        health::read(&self.test_session, NODE_NAME, TIMEOUT)
            .await
            .unwrap_or_else(|err| panic!("corrupt-node's health queryable: {err}"))
    }

    /// Asks for health until `settled` holds for its counters (see `health::read_until`).
    async fn health_until(
        &self,
        awaited: &str,
        settled: impl Fn(&MessageCounters) -> bool,
    ) -> NodeHealth {
        health::read_until(&self.test_session, NODE_NAME, TIMEOUT, awaited, |report| {
            settled(&health::messages(report))
        })
        .await
        .unwrap_or_else(|err| panic!("{err}"))
    }

    async fn stop(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        let result = tokio::time::timeout(TIMEOUT, self.node).await;
        result.expect("node did not stop").unwrap().unwrap();
    }
}

fn config(spec: &str, seed: u64) -> Option<CorruptionConfig> {
    Some(CorruptionConfig {
        spec: spec.into(),
        seed,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_raw_frame_comes_out_corrupted_with_its_spec_and_hop() {
    let harness = Harness::start("horizontal-lines:0.5", 3).await;
    let sent = frame(7);
    let out = harness.exchange(&sent).await;

    assert_eq!(
        out.corruption.as_ref().map(|c| (c.spec.as_str(), c.seed)),
        Some(("horizontal-lines:0.5", 3))
    );
    let nodes: Vec<&str> = out.hops.iter().map(|hop| hop.node.as_str()).collect();
    assert_eq!(nodes, ["test-sim", "corrupt-node"]);
    let hop = &out.hops[1];
    assert!(hop.recv_unix_ns > 0 && hop.send_unix_ns >= hop.recv_unix_ns);
    // The exact bytes the engine gives for this (seed, episode, step, camera).
    let mut expected = clean_pixels();
    Engine::new("horizontal-lines:0.5".parse().unwrap(), 3)
        .apply(
            "agentview",
            FrameId {
                episode: 4,
                step: 7,
            },
            32,
            24,
            &mut expected,
        )
        .unwrap();
    assert!(
        out.images[0].data == expected,
        "the node's bytes differ from the engine's"
    );
    assert_eq!(black_rows(&out.images[0]), 12);
    // Everything that is not an image passed through.
    assert_eq!((out.episode, out.step, out.seed), (4, 7, 1));
    assert_eq!(out.state, sent.state);
    assert_eq!(out.instruction, sent.instruction);
    assert_eq!(out.task, sent.task);
    harness.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_runtime_spec_change_takes_effect_on_the_next_frame() {
    let harness = Harness::start("none", 0).await;
    let before = harness.exchange(&frame(1)).await;
    assert_eq!(before.corruption.unwrap().spec, "none");
    assert!(before.images[0].data == clean_pixels());

    let reply = harness.query(config("horizontal-lines", 9)).await;
    assert_eq!(
        reply,
        Ok(CorruptionConfig {
            spec: "horizontal-lines:0.2".into(),
            seed: 9
        })
    );
    let after = harness.exchange(&frame(2)).await;
    let record = after.corruption.clone().unwrap();
    assert_eq!(
        (record.spec.as_str(), record.seed),
        ("horizontal-lines:0.2", 9)
    );
    assert_eq!(black_rows(&after.images[0]), 5, "round(0.2 * 24) rows");

    // A query without a payload reports, and changes nothing.
    assert_eq!(
        harness.query(None).await.unwrap().spec,
        "horizontal-lines:0.2"
    );
    assert_eq!(harness.node_stats.config_changes.load(Ordering::Relaxed), 1);
    harness.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_invalid_runtime_spec_is_refused_with_the_reason_and_the_old_one_stays() {
    let harness = Harness::start("centered-square", 2).await;
    harness.exchange(&frame(1)).await;

    let reason = harness.query(config("fog@2", 5)).await.unwrap_err();
    assert!(reason.contains("unknown corruption \"fog\""), "{reason}");
    assert!(
        reason.contains("water-drops"),
        "the reason lists valid names: {reason}"
    );
    let out_of_range = harness
        .query(config("gaussian-noise:3", 5))
        .await
        .unwrap_err();
    assert!(
        out_of_range.contains("STD must be in (0, 1]"),
        "{out_of_range}"
    );

    assert_eq!(
        harness.query(None).await,
        Ok(CorruptionConfig {
            spec: "centered-square:0.3".into(),
            seed: 2
        })
    );
    let out = harness.exchange(&frame(2)).await;
    assert_eq!(out.corruption.unwrap().spec, "centered-square:0.3");
    assert_eq!(
        harness.node_stats.config_refusals.load(Ordering::Relaxed),
        2
    );
    harness.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_are_counted_rejections_and_the_node_serves_the_next_one() {
    let harness = Harness::start("gaussian-noise:0.2", 1).await;
    harness.exchange(&frame(1)).await;

    let with_image = |width: u32, height: u32, len: usize| {
        let mut bad = frame(99);
        bad.images[0].width = width;
        bad.images[0].height = height;
        bad.images[0].data = vec![7; len].into();
        bad.encode_to_vec()
    };
    let hostile = [
        ("size_mismatch", with_image(W, H, (W * H * 3) as usize - 1)),
        ("bad_dimensions", with_image(0, 0, 0)),
        ("bad_dimensions", with_image(1 << 30, 1 << 30, 12)),
    ];
    for (kind, payload) in hostile {
        let rejected = harness.raw_stats.snapshot().rejected;
        harness.source.publish_raw(payload).await.unwrap();
        let deadline = tokio::time::Instant::now() + TIMEOUT;
        while harness.raw_stats.snapshot().rejected == rejected {
            assert!(
                tokio::time::Instant::now() < deadline,
                "{kind} never counted"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    let snapshot = harness.raw_stats.snapshot();
    assert_eq!(snapshot.rejected_by_kind.get("size_mismatch"), Some(&1));
    assert_eq!(snapshot.rejected_by_kind.get("bad_dimensions"), Some(&2));

    let out = harness.exchange(&frame(2)).await;
    assert_eq!(out.corruption.unwrap().spec, "gaussian-noise:0.2");
    assert!(out.images[0].data != clean_pixels());
    assert!(!harness.node.is_finished(), "the node went down");
    assert_eq!(harness.node_stats.failed.load(Ordering::Relaxed), 0);
    harness.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_counts_frames_and_refusals_and_names_the_spec_in_force() {
    let harness = Harness::start("horizontal-lines:0.5", 3).await;
    // One exchange first: after it, both directions are discovered, so every frame below is
    // published exactly once (the exchange itself may have resent, hence the baseline).
    harness.exchange(&frame(1)).await;
    let base = health::messages(&harness.health().await);
    for step in 2..=4 {
        harness.source.publish(&mut frame(step), 0).await.unwrap();
        // One at a time, so none replaces another in the node's latest-only slot.
        let out = base.out + step - 1;
        harness
            .health_until(&format!("{out} out"), |messages| messages.out == out)
            .await;
    }
    let mut short = frame(99);
    let len = short.images[0].data.len();
    short.images[0].data.truncate(len - 1);
    harness
        .source
        .publish_raw(short.encode_to_vec())
        .await
        .unwrap();
    let health = harness
        .health_until("the short frame rejected", |messages| {
            messages.rejected == 1
        })
        .await;

    assert_eq!(
        (health.node.as_str(), health.program.as_str(), health.pid),
        (NODE_NAME, "corrupt-node", std::process::id())
    );
    assert!(health.started_unix_ns > 0 && health.started_unix_ns <= crt_bus::wire::now_unix_ns());
    assert_eq!(health.inputs, [keys::CAM_RAW]);
    assert_eq!(health.outputs, [keys::CAM_CORRUPTED]);
    let messages = health::messages(&health);
    assert_eq!(messages.out, base.out + 3, "{health:?}");
    assert_eq!(
        messages.accepted, messages.out,
        "every accepted frame went out: {health:?}"
    );
    assert_eq!(
        messages.arrived,
        messages.accepted + messages.rejected + messages.dropped,
        "nothing pending, every arrival accounted for: {health:?}"
    );
    assert_eq!(
        messages.rejected_by_kind,
        [("size_mismatch".to_owned(), 1)].into(),
        "{health:?}"
    );
    assert_eq!(messages.failed, 0, "{health:?}");
    assert_eq!(
        health.components,
        [Component {
            role: "corruption".into(),
            id: "horizontal-lines:0.5".into(),
            ..Component::default()
        }]
    );
    assert_eq!(health::setting(&health, "seed"), Some("3"));
    assert_eq!(health::setting(&health, "config_changes"), Some("0"));
    assert_eq!(health::setting(&health, "config_refusals"), Some("0"));

    // Config and health are answered by the same loop, so the report after a config reply
    // already names what that reply put in force.
    harness.query(config("water-drops", 5)).await.unwrap();
    harness.query(config("fog@2", 5)).await.unwrap_err();
    let health = harness.health().await;
    assert_eq!(health.components[0].id, "water-drops:8", "{health:?}");
    assert_eq!(health::setting(&health, "seed"), Some("5"));
    assert_eq!(health::setting(&health, "config_changes"), Some("1"));
    assert_eq!(health::setting(&health, "config_refusals"), Some("1"));
    harness.stop().await;
}

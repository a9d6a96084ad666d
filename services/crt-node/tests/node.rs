//! crt-node as a process on a loopback bus: restoration, records, failures, backpressure.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crt_bus::health::{self, messages, setting, NodeHealth};
use crt_bus::wire::pb::RestorationStatus;
use crt_bus::wire::{now_unix_ns, Encoding, Frame, Image};
use crt_bus::{BusArgs, HopPublisher, LatestSubscriber, Limits};
use sha2::{Digest, Sha256};

const TIMEOUT: Duration = Duration::from_secs(20);

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn free_port() -> u16 {
    crt_bus::config::free_loopback_port().expect("a free loopback port")
}

/// A crt-node child process, killed when dropped. Its log is drained by a thread (an unread
/// pipe would block the node once full) and kept, so a failing test can show it.
struct Node {
    child: Child,
    log: Arc<Mutex<String>>,
}

impl Node {
    fn spawn(mut command: Command) -> Self {
        let mut child = command.spawn().expect("crt-node starts");
        let stderr = child.stderr.take().expect("stderr is piped");
        let log = Arc::new(Mutex::new(String::new()));
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut log = sink.lock().unwrap();
                log.push_str(&line);
                log.push('\n');
            }
        });
        Self { child, log }
    }

    /// The last lines the node logged, for failure messages.
    fn log_tail(&self) -> String {
        let log = self.log.lock().unwrap();
        let lines: Vec<&str> = log.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn crt_node(model: &str, port: u16, extra: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_crt-node"));
    command
        .arg("--model")
        .arg(fixture(model))
        .args(["--input", "test/in", "--output", "test/out"])
        .args(["--zenoh-port", &port.to_string()])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    command
}

fn image(camera: &str, width: u32, height: u32, pixel: impl Fn(u32, u32, u32) -> u8) -> Image {
    let mut data = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                data.push(pixel(x, y, c));
            }
        }
    }
    Image {
        camera: camera.into(),
        width,
        height,
        encoding: Encoding::Rgb8 as i32,
        data: data.into(),
    }
}

fn gradient(camera: &str, width: u32, height: u32) -> Image {
    image(camera, width, height, |x, y, c| {
        ((x * 7 + y * 3 + c * 50) % 256) as u8
    })
}

fn frame(step: u64, images: Vec<Image>) -> Frame {
    Frame {
        episode: 1,
        step,
        images,
        ..Frame::default()
    }
}

/// The test's side of the bus: publishes on the node's input, listens on its output.
struct Harness {
    session: zenoh::Session,
    input: HopPublisher,
    output: LatestSubscriber<Frame>,
    node: Node,
}

impl Harness {
    async fn start(model: &str, extra: &[&str]) -> Self {
        crt_bus::logging::init();
        let port = free_port();
        let node = Node::spawn(crt_node(model, port, extra));
        let session = BusArgs::loopback(port).open().await.unwrap();
        let output = LatestSubscriber::declare(&session, "test/out", Limits::default())
            .await
            .unwrap();
        let input = HopPublisher::declare(&session, "test/in", "test-source")
            .await
            .unwrap();
        assert!(
            input.wait_for_subscriber(TIMEOUT).await.unwrap(),
            "crt-node never subscribed to test/in within {TIMEOUT:?}; its log:\n{}",
            node.log_tail()
        );
        Self {
            session,
            input,
            output,
            node,
        }
    }

    async fn restore(&self, mut frame: Frame) -> Frame {
        let step = frame.step;
        self.input.publish(&mut frame, now_unix_ns()).await.unwrap();
        match tokio::time::timeout(TIMEOUT, self.output.recv()).await {
            Ok(received) => received.message,
            Err(_) => panic!(
                "no restored frame for step {step} within {TIMEOUT:?}; node health: {:?}; its log:\n{}",
                self.health().await,
                self.node.log_tail()
            ),
        }
    }

    /// The node's health report, asked until the node's queryable is reachable.
    async fn health(&self) -> NodeHealth {
        health::read(&self.session, "crt-node", TIMEOUT)
            .await
            .unwrap_or_else(|err| panic!("{err}; crt-node's log:\n{}", self.node.log_tail()))
    }

    /// Asks for health until `settled` holds for the report, and returns that report; fails
    /// after `patience` with what was awaited and the last report seen.
    async fn health_until(
        &self,
        awaited: &str,
        patience: Duration,
        settled: impl Fn(&NodeHealth) -> bool,
    ) -> NodeHealth {
        health::read_until(&self.session, "crt-node", patience, awaited, settled)
            .await
            .unwrap_or_else(|err| panic!("{err}; crt-node's log:\n{}", self.node.log_tail()))
    }
}

fn statuses(frame: &Frame) -> Vec<RestorationStatus> {
    let record = frame.restoration.as_ref().expect("a restoration record");
    record.images.iter().map(|image| image.status()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_camera_is_restored_and_the_frame_says_by_what() {
    let harness = Harness::start("identity-dynamic.onnx", &[]).await;
    let sent = frame(
        4,
        vec![gradient("agentview", 24, 16), gradient("wrist", 8, 8)],
    );
    let restored = harness.restore(sent.clone()).await;

    // The identity model returns its input: the u8 → f32 → u8 trip must be exact.
    assert_eq!(restored.images, sent.images);
    let record = restored.restoration.as_ref().unwrap();
    assert_eq!(record.model_id, "identity");
    let file_hash: String =
        Sha256::digest(std::fs::read(fixture("identity-dynamic.onnx")).unwrap())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
    assert_eq!(record.model_sha256, file_hash);
    assert_eq!(record.mode, "always");
    assert_eq!(statuses(&restored), vec![RestorationStatus::Restored; 2]);
    let cameras: Vec<&str> = record.images.iter().map(|i| i.camera.as_str()).collect();
    assert_eq!(cameras, ["agentview", "wrist"]);

    let nodes: Vec<&str> = restored.hops.iter().map(|hop| hop.node.as_str()).collect();
    assert_eq!(nodes, ["test-source", "crt-node"]);
    let hop = &restored.hops[1];
    assert!(hop.recv_unix_ns <= hop.send_unix_ns);
    assert!(restored.hops[0].send_unix_ns <= hop.recv_unix_ns);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fixed_size_model_sees_its_size_and_the_frame_keeps_its_own() {
    let harness = Harness::start("invert-fixed32.onnx", &[]).await;

    // At the model's size: 1 - x, byte for byte.
    let native = gradient("corner2", 32, 32);
    let restored = harness.restore(frame(0, vec![native.clone()])).await;
    let inverted: Vec<u8> = native.data.iter().map(|v| 255 - v).collect();
    assert_eq!(restored.images[0].data, inverted);

    // Another size goes through resize in and out; a flat image stays flat, so it is exact too.
    let flat = image("corner2", 48, 40, |_, _, c| [100, 20, 250][c as usize]);
    let restored = harness.restore(frame(1, vec![flat])).await;
    let image = &restored.images[0];
    assert_eq!(
        (image.width, image.height, image.data.len()),
        (48, 40, 48 * 40 * 3)
    );
    assert!(image.data.chunks(3).all(|p| p == [155, 235, 5]));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_inference_passes_the_frame_on_unrestored_and_flagged() {
    let harness = Harness::start("reshape-fixed8.onnx", &[]).await;

    let fits = harness
        .restore(frame(0, vec![gradient("corner2", 8, 8)]))
        .await;
    assert_eq!(statuses(&fits), vec![RestorationStatus::Restored]);

    let too_big = gradient("corner2", 16, 16);
    let failed = harness.restore(frame(1, vec![too_big.clone()])).await;
    assert_eq!(statuses(&failed), vec![RestorationStatus::Failed]);
    assert_eq!(
        failed.images[0], too_big,
        "a failed image must pass unchanged"
    );
    assert_eq!(failed.hops.last().unwrap().node, "crt-node");

    // And the node carries on.
    let again = harness
        .restore(frame(2, vec![gradient("corner2", 8, 8)]))
        .await;
    assert_eq!(statuses(&again), vec![RestorationStatus::Restored]);

    let health = harness.health().await;
    let counted = messages(&health);
    assert_eq!((counted.out, counted.failed), (3, 1), "{health:?}");
    assert_eq!(setting(&health, "images_failed"), Some("1"), "{health:?}");
    let model = &health.components[0];
    assert_eq!(
        (model.role.as_str(), model.id.as_str()),
        ("model", "reshape8")
    );
    assert_eq!(setting(&health, "provider"), Some("cpu"), "{health:?}");
    // Who answered: the node's identity and its keys.
    assert_eq!(
        (health.node.as_str(), health.program.as_str(), health.pid),
        ("crt-node", "crt-node", harness.node.child.id())
    );
    assert_eq!(
        (health.inputs, health.outputs),
        (vec!["test/in".to_owned()], vec!["test/out".to_owned()])
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_frames_are_counted_and_the_node_stays_up() {
    let harness = Harness::start("identity-dynamic.onnx", &[]).await;
    let mut lying = gradient("corner2", 4, 4);
    lying.width = 100_000;
    let mut short = gradient("corner2", 4, 4);
    short.data.truncate(short.data.len() - 1);
    use prost::Message;
    for (sent, payload) in [
        b"\xff\xfe garbage".to_vec(),
        frame(0, vec![lying]).encode_to_vec(),
        frame(0, vec![short]).encode_to_vec(),
    ]
    .into_iter()
    .enumerate()
    {
        harness.input.publish_raw(payload).await.unwrap();
        // One at a time: wait until the node has judged it, so none replaces another unseen.
        let rejected = sent as u64 + 1;
        harness
            .health_until(&format!("{rejected} rejected"), TIMEOUT, |health| {
                messages(health).rejected == rejected
            })
            .await;
    }
    let good = harness
        .restore(frame(5, vec![gradient("corner2", 8, 8)]))
        .await;
    assert_eq!(good.step, 5);
    let health = harness.health().await;
    let counted = messages(&health);
    assert_eq!(counted.rejected, 3, "{health:?}");
    let by_kind = |kind: &str| counted.rejected_by_kind.get(kind).copied();
    assert_eq!(by_kind("malformed"), Some(1), "{health:?}");
    assert_eq!(by_kind("bad_dimensions"), Some(1), "{health:?}");
    assert_eq!(by_kind("size_mismatch"), Some(1), "{health:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_faster_than_inference_are_dropped_and_counted_exactly() {
    // The real CRT fixture at 480x480 takes far longer per frame than publishing one.
    let harness = Harness::start("crt-tiny.onnx", &[]).await;
    const SENT: u64 = 12;
    for step in 0..SENT {
        let mut next = frame(step, vec![gradient("corner2", 480, 480)]);
        harness
            .input
            .publish(&mut next, now_unix_ns())
            .await
            .unwrap();
    }
    // Wait until every frame is accounted for: published, dropped or rejected.
    let health = harness
        .health_until(
            &format!("all {SENT} frames in and out or dropped"),
            Duration::from_secs(120),
            |health| {
                let frames = messages(health);
                frames.arrived == SENT && frames.out + frames.dropped == SENT
            },
        )
        .await;
    let frames = messages(&health);
    assert_eq!(frames.rejected, 0, "{health:?}");
    assert!(frames.dropped > 0, "expected drops: {health:?}");
    // The newest frame always survives: latest-only never drops the last one. The node counts
    // a frame before it sends it, so the last one may still be on its way: wait for it.
    let mut seen = Vec::new();
    while seen.last() != Some(&(SENT - 1)) {
        match tokio::time::timeout(TIMEOUT, harness.output.recv()).await {
            Ok(received) => seen.push(received.message.step),
            Err(_) => panic!("step {} never came out; came out: {seen:?}", SENT - 1),
        }
    }
    assert!(
        seen.windows(2).all(|pair| pair[0] < pair[1]),
        "out of order: {seen:?}"
    );
}

fn startup_error(model: PathBuf) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_crt-node"))
        .arg("--model")
        .arg(&model)
        .args(["--zenoh-port", &free_port().to_string()])
        .output()
        .expect("crt-node runs");
    assert!(
        !output.status.success(),
        "crt-node accepted {}",
        model.display()
    );
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn a_missing_model_is_refused_with_its_path() {
    let error = startup_error(PathBuf::from("/nonexistent/model.onnx"));
    assert!(
        error.contains("cannot read model /nonexistent/model.onnx"),
        "{error}"
    );
}

#[test]
fn a_file_that_is_not_onnx_is_refused() {
    let path = std::env::temp_dir().join(format!("crt-node-not-onnx-{}.onnx", std::process::id()));
    std::fs::write(&path, b"this is not an ONNX model").unwrap();
    let error = startup_error(path.clone());
    let _ = std::fs::remove_file(&path);
    assert!(error.contains("is not a loadable ONNX model"), "{error}");
}

#[test]
fn a_model_with_the_wrong_input_rank_is_refused() {
    let error = startup_error(fixture("wrong-rank.onnx"));
    assert!(
        error.contains("does not fit the restoration contract"),
        "{error}"
    );
    assert!(error.contains("rank 2"), "{error}");
}

fn fixture_arg(name: &str) -> String {
    fixture(name).display().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_detect_gate_passes_clean_images_bit_identical_and_restores_the_rest() {
    let detector = fixture_arg("detector-dark.onnx");
    let harness = Harness::start(
        "invert-with-mask.onnx",
        &["--gate", "detect", "--detector", &detector],
    )
    .await;
    // The fixture detector calls an image corrupted when it is dark (mean below 0.3).
    let bright = image("agentview", 16, 12, |x, y, c| {
        (150 + (x * 5 + y * 3 + c * 7) % 100) as u8
    });
    let dark = image("wrist", 16, 12, |x, y, _| ((x + y) % 40) as u8);
    let restored = harness
        .restore(frame(0, vec![bright.clone(), dark.clone()]))
        .await;

    assert_eq!(
        restored.images[0], bright,
        "a clean image must pass bit for bit"
    );
    let inverted: Vec<u8> = dark.data.iter().map(|v| 255 - v).collect();
    assert_eq!(restored.images[1].data, inverted);

    let record = restored.restoration.as_ref().unwrap();
    assert_eq!(record.mode, "detect");
    assert_eq!(
        statuses(&restored),
        vec![
            RestorationStatus::PassedThrough,
            RestorationStatus::Restored
        ]
    );
    let scores: Vec<Option<f32>> = record.images.iter().map(|i| i.detector_score).collect();
    assert_eq!(scores, vec![Some(0.0), Some(1.0)]);
    let kinds: Vec<Option<&str>> = record
        .images
        .iter()
        .map(|i| i.detected_corruption.as_deref())
        .collect();
    assert_eq!(kinds, vec![Some("bright"), Some("dark")]);

    let health = harness.health().await;
    assert_eq!(setting(&health, "gate"), Some("detect"), "{health:?}");
    assert_eq!(setting(&health, "threshold"), Some("0.5"), "{health:?}");
    assert_eq!(
        setting(&health, "images_passed_through"),
        Some("1"),
        "{health:?}"
    );
    let roles: Vec<&str> = health.components.iter().map(|c| c.role.as_str()).collect();
    assert_eq!(roles, ["model", "detector"], "{health:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_threshold_decides_which_side_a_score_falls_on() {
    let detector = fixture_arg("detector-dark.onnx");
    // Scores at or above the threshold are restored: at 0, even an image scored clean (0.0) is.
    let harness = Harness::start(
        "invert-with-mask.onnx",
        &[
            "--gate",
            "detect",
            "--detector",
            &detector,
            "--threshold",
            "0",
        ],
    )
    .await;
    let bright = image("agentview", 8, 8, |_, _, _| 200);
    let restored = harness.restore(frame(0, vec![bright])).await;
    assert!(restored.images[0].data.iter().all(|&v| v == 55));
    assert_eq!(statuses(&restored), vec![RestorationStatus::Restored]);
    let record = restored.restoration.as_ref().unwrap();
    assert_eq!(record.images[0].detector_score, Some(0.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_blend_gate_keeps_the_input_where_the_mask_says_clean() {
    let harness = Harness::start("invert-with-mask.onnx", &["--gate", "blend"]).await;
    // Red 0 (the fixture's mask says corrupted) on one half, red 255 (clean) on the other; the
    // second camera has the halves the other way round, so each image must get its own mask.
    let split = |camera, corrupted_left: bool| {
        image(camera, 8, 4, move |x, _, c| {
            match (c, (x < 4) == corrupted_left) {
                (0, true) => 0,
                (0, false) => 255,
                _ => 60,
            }
        })
    };
    let inputs = vec![split("corner2", true), split("corner3", false)];
    let restored = harness.restore(frame(0, inputs.clone())).await;
    for (camera, (got, input)) in restored.images.iter().zip(&inputs).enumerate() {
        for (pixel, (out, original)) in got.data.chunks(3).zip(input.data.chunks(3)).enumerate() {
            if original[0] == 0 {
                assert_eq!(
                    out,
                    [255, 195, 195],
                    "camera {camera} pixel {pixel} should be restored (inverted)"
                );
            } else {
                assert_eq!(
                    out, original,
                    "camera {camera} pixel {pixel} should keep the input"
                );
            }
        }
    }
    assert_eq!(restored.restoration.as_ref().unwrap().mode, "blend");
}

fn startup_error_with(model: &str, extra: &[&str]) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_crt-node"))
        .arg("--model")
        .arg(fixture(model))
        .args(extra)
        .args(["--zenoh-port", &free_port().to_string()])
        .output()
        .expect("crt-node runs");
    assert!(
        !output.status.success(),
        "crt-node accepted {model} {extra:?}"
    );
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn gates_missing_what_they_need_are_refused_at_start_up() {
    let error = startup_error_with("identity-dynamic.onnx", &["--gate", "detect"]);
    assert!(error.contains("--gate detect needs --detector"), "{error}");
    let error = startup_error_with("identity-dynamic.onnx", &["--gate", "blend"]);
    assert!(
        error.contains("needs a model with a \"mask\" output"),
        "{error}"
    );
    let wrong = fixture_arg("identity-dynamic.onnx");
    let error = startup_error_with(
        "identity-dynamic.onnx",
        &["--gate", "detect", "--detector", &wrong],
    );
    assert!(
        error.contains("does not fit the detector contract"),
        "{error}"
    );
}

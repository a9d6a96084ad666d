//! Shared pieces of the bus tools.

pub mod percentiles;

use crt_bus::health::NodeHealth;
use crt_bus::wire::Frame;
use sha2::{Digest, Sha256};

/// One JSON object per frame: what a person (or a test in another language) needs to check
/// that a frame arrived whole, without the pixel bytes themselves.
pub fn frame_summary(key: &str, frame: &Frame, recv_unix_ns: u64) -> serde_json::Value {
    let images: Vec<_> = frame
        .images
        .iter()
        .map(|image| {
            serde_json::json!({
                "camera": image.camera,
                "width": image.width,
                "height": image.height,
                "bytes": image.data.len(),
                "sha256": hex(&Sha256::digest(&image.data)),
            })
        })
        .collect();
    let hops: Vec<_> = frame
        .hops
        .iter()
        .map(|hop| {
            serde_json::json!({
                "node": hop.node,
                "recv_unix_ns": hop.recv_unix_ns,
                "send_unix_ns": hop.send_unix_ns,
            })
        })
        .collect();
    serde_json::json!({
        "key": key,
        "episode": frame.episode,
        "step": frame.step,
        "seed": frame.seed,
        "task": frame.task,
        "instruction": frame.instruction,
        "state": frame.state,
        "corruption": frame.corruption.as_ref().map(|c| &c.spec),
        "images": images,
        "hops": hops,
        "recv_unix_ns": recv_unix_ns,
    })
}

/// One JSON object per node health report, field for field as `crt.v1.NodeHealth` names them
/// (64-bit counts as JSON numbers, maps as objects with sorted keys). A report without
/// `messages` has `"messages": null`.
pub fn health_summary(health: &NodeHealth) -> serde_json::Value {
    let messages = health.messages.as_ref().map(|m| {
        serde_json::json!({
            "arrived": m.arrived,
            "accepted": m.accepted,
            "rejected": m.rejected,
            "rejected_by_kind": m.rejected_by_kind,
            "dropped": m.dropped,
            "out": m.out,
            "failed": m.failed,
        })
    });
    let components: Vec<_> = health
        .components
        .iter()
        .map(|c| serde_json::json!({ "role": c.role, "id": c.id, "sha256": c.sha256, "path": c.path }))
        .collect();
    let latency: Vec<_> = health
        .latency
        .iter()
        .map(|l| {
            serde_json::json!({
                "name": l.name,
                "count": l.count,
                "p50_us": l.p50_us,
                "p90_us": l.p90_us,
                "p99_us": l.p99_us,
                "max_us": l.max_us,
            })
        })
        .collect();
    serde_json::json!({
        "node": health.node,
        "program": health.program,
        "pid": health.pid,
        "started_unix_ns": health.started_unix_ns,
        "inputs": health.inputs,
        "outputs": health.outputs,
        "messages": messages,
        "components": components,
        "latency": latency,
        "settings": health.settings,
    })
}

/// Lower-case hex of a byte string.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|byte| format!("{byte:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use crt_bus::health::{Component, LatencySummary, MessageCounters};

    use super::*;

    #[test]
    fn a_health_summary_names_every_field_as_the_schema_does() {
        let health = NodeHealth {
            node: "crt-node".into(),
            program: "crt-node".into(),
            pid: 42,
            started_unix_ns: u64::MAX,
            inputs: vec!["robot/cam/corrupted".into()],
            outputs: vec!["robot/cam/restored".into()],
            messages: Some(MessageCounters {
                arrived: 5,
                accepted: 3,
                rejected: 1,
                rejected_by_kind: [("malformed".to_owned(), 1)].into(),
                dropped: 1,
                out: 3,
                failed: 1,
            }),
            components: vec![Component {
                role: "model".into(),
                id: "crt".into(),
                sha256: "ab".into(),
                path: "m.onnx".into(),
            }],
            latency: vec![LatencySummary {
                name: "hop".into(),
                count: 3,
                p50_us: 10,
                p90_us: 20,
                p99_us: 30,
                max_us: 40,
            }],
            settings: [("gate".to_owned(), "detect".to_owned())].into(),
        };
        assert_eq!(
            health_summary(&health),
            serde_json::json!({
                "node": "crt-node",
                "program": "crt-node",
                "pid": 42,
                "started_unix_ns": u64::MAX,
                "inputs": ["robot/cam/corrupted"],
                "outputs": ["robot/cam/restored"],
                "messages": {
                    "arrived": 5, "accepted": 3, "rejected": 1,
                    "rejected_by_kind": { "malformed": 1 },
                    "dropped": 1, "out": 3, "failed": 1,
                },
                "components": [{ "role": "model", "id": "crt", "sha256": "ab", "path": "m.onnx" }],
                "latency": [{
                    "name": "hop", "count": 3, "p50_us": 10, "p90_us": 20, "p99_us": 30, "max_us": 40,
                }],
                "settings": { "gate": "detect" },
            })
        );
        let bare = health_summary(&NodeHealth::default());
        assert_eq!(bare["messages"], serde_json::Value::Null);
    }
}

//! Shared pieces of the bus tools.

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

/// Lower-case hex of a byte string.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|byte| format!("{byte:02x}")).collect()
}

//! Key expressions of the pipeline. The Python side mirrors them in `crt_bridge/bus/keys.py`.
//!
//! Frames and actions are published; every node's control plane (health, configuration) is a
//! queryable, so a query is the request and its reply the answer (see
//! `protos/crt/v1/messages.proto`).

/// Clean frames straight from the simulator (or camera).
pub const CAM_RAW: &str = "robot/cam/raw";
/// Frames after corrupt-node applied its corruption spec.
pub const CAM_CORRUPTED: &str = "robot/cam/corrupted";
/// Frames after crt-node restored them.
pub const CAM_RESTORED: &str = "robot/cam/restored";
/// Actions chosen by the policy, one per step.
pub const ACTION: &str = "robot/action";
/// Runtime configuration queryables; each configurable node answers on one key below it. A
/// query carrying a config sets it, an empty one changes nothing; either way the reply is the
/// config in force.
pub const CONFIG_ALL: &str = "robot/config/**";
/// corrupt-node's spec and seed: `crt.v1.CorruptionConfig` in the query and the reply.
pub const CONFIG_CORRUPT: &str = "robot/config/corrupt";
/// The policy node's `crt.v1.VlaConfig` (the frame key it acts on) in the query and the reply.
pub const CONFIG_VLA: &str = "robot/config/vla";

/// Health queryables, one per node on `robot/health/<node name>`, each answering an empty query
/// with a `crt.v1.NodeHealth` (see [`crate::health`]). A get on this key asks every node.
pub const HEALTH_ALL: &str = "robot/health/**";

/// The health key of the node called `node`.
pub fn health(node: &str) -> String {
    format!("robot/health/{node}")
}

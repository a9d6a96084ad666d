//! Key expressions of the pipeline. The Python side mirrors them in `crt_bridge/keys.py`.

/// Clean frames straight from the simulator (or camera).
pub const CAM_RAW: &str = "robot/cam/raw";
/// Frames after corrupt-node applied its corruption spec.
pub const CAM_CORRUPTED: &str = "robot/cam/corrupted";
/// Frames after crt-node restored them.
pub const CAM_RESTORED: &str = "robot/cam/restored";
/// Actions chosen by the policy, one per step.
pub const ACTION: &str = "robot/action";
/// Runtime control of the nodes; each node owns one key below it.
pub const CONFIG_ALL: &str = "robot/config/**";
/// corrupt-node's spec and seed (`crt.v1.CorruptionConfig`).
pub const CONFIG_CORRUPT: &str = "robot/config/corrupt";

/// Health and status queryables; each node answers on `robot/health/<node name>`.
pub const HEALTH_ALL: &str = "robot/health/**";

/// The health key of the node called `node`.
pub fn health(node: &str) -> String {
    format!("robot/health/{node}")
}

"""Key expressions of the pipeline; mirrors ``services/bus/src/keys.rs``."""

CAM_RAW = "robot/cam/raw"
CAM_CORRUPTED = "robot/cam/corrupted"
CAM_RESTORED = "robot/cam/restored"
ACTION = "robot/action"
CONFIG_ALL = "robot/config/**"
CONFIG_CORRUPT = "robot/config/corrupt"  # crt.v1.CorruptionConfig, corrupt-node's queryable
CONFIG_VLA = "robot/config/vla"  # crt.v1.VlaConfig, the policy node's queryable
HEALTH_ALL = "robot/health/**"


def health(node: str) -> str:
    """The health key of the node called ``node``: a queryable answering ``crt.v1.NodeHealth``."""
    return f"robot/health/{node}"

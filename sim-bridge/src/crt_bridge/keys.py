"""Key expressions of the pipeline; mirrors ``services/bus/src/keys.rs``."""

CAM_RAW = "robot/cam/raw"
CAM_CORRUPTED = "robot/cam/corrupted"
CAM_RESTORED = "robot/cam/restored"
ACTION = "robot/action"
CONFIG_ALL = "robot/config/**"
CONFIG_CORRUPT = "robot/config/corrupt"
HEALTH_ALL = "robot/health/**"


def health(node: str) -> str:
    """The health key of the node called ``node``."""
    return f"robot/health/{node}"

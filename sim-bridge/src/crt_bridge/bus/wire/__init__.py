"""Wire types generated from ``protos/crt/v1/messages.proto`` by ``make protos``.

The generated module is a build product (git-ignored), so a checkout that skipped the build step
gets a message that says what to run instead of a bare ImportError.
"""

try:
    from crt_bridge.bus.wire import messages_pb2 as pb
except ImportError as err:  # pragma: no cover - exercised only on a broken install
    raise ImportError(
        "crt_bridge.bus.wire.messages_pb2 is missing: generate it from protos/ with `make protos`"
    ) from err

Action = pb.Action
Component = pb.Component
CorruptionConfig = pb.CorruptionConfig
CorruptionRecord = pb.CorruptionRecord
Encoding = pb.Encoding
Frame = pb.Frame
Hop = pb.Hop
Image = pb.Image
LatencySummary = pb.LatencySummary
MessageCounters = pb.MessageCounters
NodeHealth = pb.NodeHealth
RestorationRecord = pb.RestorationRecord
RestorationStatus = pb.RestorationStatus
VlaConfig = pb.VlaConfig
ENCODING_RGB8 = pb.ENCODING_RGB8

__all__ = [
    "Action",
    "Component",
    "CorruptionConfig",
    "CorruptionRecord",
    "ENCODING_RGB8",
    "Encoding",
    "Frame",
    "Hop",
    "Image",
    "LatencySummary",
    "MessageCounters",
    "NodeHealth",
    "RestorationRecord",
    "RestorationStatus",
    "VlaConfig",
    "pb",
]

"""Imported by LeRobot's plugin discovery: registers ``crt_pixel`` (``crt_bridge.vla.pixel_policy``)
and ``crt_pixel_mt`` (``crt_bridge.vla.pixel_mt_policy``), and names ``CrtRestoreStep``, the
in-process restorer a saved policy's preprocessor can carry."""

from crt_bridge.restore.step import CrtRestoreStep
from crt_bridge.vla.pixel_mt_policy import CrtPixelMtConfig, CrtPixelMtPolicy
from crt_bridge.vla.pixel_policy import CrtPixelConfig, CrtPixelPolicy

__all__ = ["CrtPixelConfig", "CrtPixelMtConfig", "CrtPixelMtPolicy", "CrtPixelPolicy", "CrtRestoreStep"]

"""Restoration in-process: crt-node's restorer in Python, and the LeRobot processor step built on it.

- :mod:`.contract` checks an ONNX generator or detector against the contract crt-node checks.
- :mod:`.pixels` converts and resizes images exactly as crt-node does (same rounding), so both
  paths give the same pixels.
- :mod:`.restorer` restores a frame's images through a gate (``always``, ``detect``, ``blend``).
- :mod:`.step` is ``CrtRestoreStep``, a LeRobot ``ObservationProcessorStep`` any saved policy can
  carry in its ``policy_preprocessor.json``; :mod:`.cli` (``crt-lerobot``) inserts and removes it.
"""

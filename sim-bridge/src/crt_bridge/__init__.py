"""Python side of the CRT restoration pipeline.

The pipeline is a chain of Zenoh nodes (see ``protos/crt/v1/messages.proto`` for the wire types):
``robot/cam/raw`` -> corrupt-node -> ``robot/cam/corrupted`` -> crt-node -> ``robot/cam/restored``
-> VLA node -> ``robot/action`` -> simulator bridge. This package holds the bus
(:mod:`crt_bridge.bus`), the simulator bridges and the VLA node.
"""

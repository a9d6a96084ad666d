"""Python side of the CRT restoration pipeline, laid out as the data flows.

``robot/cam/raw`` -> corrupt-node -> ``robot/cam/corrupted`` -> crt-node -> ``robot/cam/restored``
-> VLA node -> ``robot/action`` -> simulator bridge (the wire types: ``protos/crt/v1/messages.proto``).

- :mod:`crt_bridge.bus`: the bus, the twin of the Rust ``crt-bus`` crate (session, hop-stamping
  publisher, latest-only subscriber, validation, queries, health);
- :mod:`crt_bridge.sim`: the simulators (Meta-World, LIBERO-10), the bridge loop and ``crt-sim``,
  the scripted expert (``crt-expert``);
- :mod:`crt_bridge.data`: clean frame sets and their pairing through ``crt-corrupt --pairs``
  (``crt-dataset``);
- :mod:`crt_bridge.vla`: the policy node (``crt-vla``), its failover, the pixel policy of ours and
  its training;
- :mod:`crt_bridge.eval`: the closed-loop evaluation (``crt-eval``);
- :mod:`crt_bridge.tools`: ``crt-probe-py`` and ``crt-latency``;
- :mod:`crt_bridge.binaries`: where the Rust binaries are.
"""

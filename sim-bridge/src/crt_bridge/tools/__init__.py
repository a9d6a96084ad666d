"""Command-line tools for looking at the bus: ``crt-probe-py`` (publish / tap frames) and
``crt-latency`` (per-hop latency from the hop stamps)."""

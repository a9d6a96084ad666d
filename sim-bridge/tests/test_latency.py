"""crt-latency's arithmetic on hand-made hops."""

from crt_bridge.bus.hops import HopLatencies, markdown, write_report
from crt_bridge.bus.wire import Hop


def hops(*stamps):
    return [Hop(node=node, recv_unix_ns=recv, send_unix_ns=send) for node, recv, send in stamps]


def test_segments_are_node_times_transfers_and_the_loop():
    latencies = HopLatencies()
    ms = 1_000_000
    latencies.add(hops(("sim", 0, 1 * ms), ("corrupt", 3 * ms, 4 * ms), ("vla", 6 * ms, 16 * ms)), 20 * ms)
    by_segment = {row["segment"]: row["p50_ms"] for row in latencies.summary()}
    assert by_segment == {
        "sim": 1.0,
        "sim -> corrupt": 2.0,
        "corrupt": 1.0,
        "corrupt -> vla": 2.0,
        "vla": 10.0,
        "vla -> crt-latency": 4.0,
        "loop": 19.0,
    }


def test_percentiles_and_the_sample_cap(tmp_path):
    latencies = HopLatencies(max_samples=50)
    for i in range(100):
        latencies.add(hops(("sim", 0, i * 1_000_000)), i * 1_000_000)
    rows = {row["segment"]: row for row in latencies.summary()}
    assert rows["sim"]["count"] == 50
    assert rows["sim"]["max_ms"] == 49.0
    assert latencies.truncated == 150  # three segments, fifty refused each
    written = write_report(latencies, tmp_path)
    assert (tmp_path / "latency.png").stat().st_size > 0
    assert "| sim | 50 |" in markdown(written)


def test_the_last_segment_is_named_after_the_receiver():
    latencies = HopLatencies(receiver="sim-bridge")
    latencies.add(hops(("crt-vla", 0, 1)), 3)
    assert "crt-vla -> sim-bridge" in {row["segment"] for row in latencies.summary()}

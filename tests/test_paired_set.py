"""A clean frame set from two Meta-World tasks (scripted expert, successes only) and its paired sets
through the Rust corruption engine: ids align, and clean differs from corrupted exactly where the
spec says."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

SIZE = 64
TASKS = ["metaworld/reach-v3", "metaworld/drawer-close-v3"]


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def clean_set(tmp_path_factory):
    from crt_bridge.sim.gl import backend_works

    if not os.environ.get("MUJOCO_GL") and not (backend_works("egl") or backend_works("osmesa")):
        pytest.skip("no headless OpenGL (neither EGL nor OSMesa): Meta-World cannot render here")
    from crt_bridge.data.recorders import record_metaworld

    out = tmp_path_factory.mktemp("clean")
    record_metaworld(out, TASKS, episodes=1, seed=11, width=SIZE, height=SIZE, cameras=None, every=3)
    return out


def _pairs(clean_set: Path, tmp_path: Path, rust_bin, spec: str, seed: int = 5) -> tuple[Path, list[dict]]:
    from crt_bridge.data.pairs import build_pairs

    out = tmp_path / spec.replace(":", "_")
    count = build_pairs(clean_set, out, spec=spec, seed=seed, binary=rust_bin("crt-corrupt"))
    pairs = _lines(out / "pairs.jsonl")
    assert count == len(pairs) > 0
    return out, pairs


def _load(path: Path) -> np.ndarray:
    from crt_bridge.data.clean_set import read_png

    return read_png(path).astype(np.int16)


def test_clean_set_holds_only_successful_expert_episodes_of_both_tasks(clean_set):
    episodes = _lines(clean_set / "episodes.jsonl")
    assert sorted(e["task"] for e in episodes) == sorted(TASKS)
    assert all(e["success"] for e in episodes)
    index = _lines(clean_set / "index.jsonl")
    assert {row["task"] for row in index} == set(TASKS)
    for row in index:
        assert row["camera"] == "corner2" and row["step"] % 3 == 0
        image = _load(clean_set / row["path"])
        assert image.shape == (SIZE, SIZE, 3)
    # Steps of an episode are distinct frames: the arm moves.
    rows = [r for r in index if r["episode"] == episodes[0]["episode"]]
    first, last = rows[0], rows[-1]
    assert np.abs(_load(clean_set / first["path"]) - _load(clean_set / last["path"])).mean() > 0.5


def test_pairs_align_and_horizontal_lines_black_out_exactly_the_changed_rows(clean_set, tmp_path, rust_bin):
    out, pairs = _pairs(clean_set, tmp_path, rust_bin, "horizontal-lines:0.5")
    index = _lines(clean_set / "index.jsonl")
    ids = lambda rows: sorted((r["task"], r["episode"], r["step"], r["camera"]) for r in rows)  # noqa: E731
    assert ids(pairs) == ids(index), "the paired set lost or invented frames"
    expected_rows = round(0.5 * SIZE)
    row_sets = set()
    for pair in pairs:
        clean, corrupted = _load(out / pair["clean"]), _load(out / pair["corrupted"])
        assert np.array_equal(clean, _load(clean_set / pair["clean"].removeprefix("clean/")))
        changed = np.flatnonzero(np.any(clean != corrupted, axis=(1, 2)))
        black = np.flatnonzero(np.all(corrupted == 0, axis=(1, 2)))
        assert not np.any(np.all(clean == 0, axis=(1, 2))), "a clean row is black: the check below needs none"
        assert set(changed) == set(black), f"{pair['corrupted']}: rows changed that are not black, or vice versa"
        assert len(black) == expected_rows, f"{pair['corrupted']}: {len(black)} black rows, expected {expected_rows}"
        row_sets.add(tuple(black))
    # Scan lines are drawn afresh per frame.
    assert len(row_sets) > len(pairs) // 2


def test_centered_square_changes_only_the_centre_and_pairs_replay_bit_for_bit(clean_set, tmp_path, rust_bin):
    out, pairs = _pairs(clean_set, tmp_path, rust_bin, "centered-square:0.25")
    side = round(0.25 * SIZE)
    x0 = y0 = (SIZE - side) // 2
    inside = np.zeros((SIZE, SIZE), dtype=bool)
    inside[y0 : y0 + side, x0 : x0 + side] = True
    for pair in pairs:
        clean, corrupted = _load(out / pair["clean"]), _load(out / pair["corrupted"])
        assert np.all(corrupted[inside] == 0)
        assert np.array_equal(corrupted[~inside], clean[~inside])
    # Same spec, same seed: the same bytes again (the engine's draws are seeded per frame).
    again, _ = _pairs(clean_set, tmp_path / "again", rust_bin, "gaussian-noise:0.2", seed=3)
    once, _ = _pairs(clean_set, tmp_path / "once", rust_bin, "gaussian-noise:0.2", seed=3)
    other, _ = _pairs(clean_set, tmp_path / "other", rust_bin, "gaussian-noise:0.2", seed=4)
    sample = pairs[len(pairs) // 2]["corrupted"]
    assert (again / sample).read_bytes() == (once / sample).read_bytes()
    assert not np.array_equal(_load(again / sample), _load(other / sample))


def test_pairing_refuses_what_is_not_a_clean_set(tmp_path, rust_bin):
    from crt_bridge.data.pairs import build_pairs

    with pytest.raises(FileNotFoundError, match="not a clean set"):
        build_pairs(tmp_path, tmp_path / "out", spec="water-drops", seed=0, binary=rust_bin("crt-corrupt"))


def test_a_held_out_test_set_comes_from_the_test_seeds_and_says_so(tmp_path):
    from crt_bridge.data.clean_set import META
    from crt_bridge.data.cli import main as crt_dataset

    # A training seed cannot make a test set, and a test seed cannot make a training set.
    assert crt_dataset(["metaworld", str(tmp_path / "a"), "--task", "reach-v3", "--seed", "11",
                        "--purpose", "test", "--width", "32"]) == 2
    assert crt_dataset(["metaworld", str(tmp_path / "b"), "--task", "reach-v3", "--seed", "1000",
                        "--width", "32"]) == 2
    out = tmp_path / "test-set"
    assert crt_dataset(["metaworld", str(out), "--task", "reach-v3", "--seed", "1000", "--purpose", "test",
                        "--width", "32", "--every", "20"]) == 0
    assert json.loads((out / META).read_text())["purpose"] == "test"


def test_a_held_out_dev_set_comes_from_the_dev_seeds_and_says_so(tmp_path):
    from crt_bridge.data.clean_set import META
    from crt_bridge.data.cli import main as crt_dataset

    # Dev sets choose between trained models: neither a training nor a test seed makes one.
    for seed in ("11", "1000"):
        assert crt_dataset(["metaworld", str(tmp_path / seed), "--task", "reach-v3", "--seed", seed,
                            "--purpose", "dev", "--width", "32"]) == 2
    out = tmp_path / "dev-set"
    assert crt_dataset(["metaworld", str(out), "--task", "reach-v3", "--seed", "500", "--purpose", "dev",
                        "--width", "32", "--every", "20"]) == 0
    assert json.loads((out / META).read_text())["purpose"] == "dev"

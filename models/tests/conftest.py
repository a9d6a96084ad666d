import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(2)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def make_paired_sets(tmp_path_factory):
    """Paired sets the way the project makes them: a procedural clean set (crt-dataset synthetic)
    through the Rust engine (crt-corrupt --pairs), one set per spec. Returns their folders."""
    from crt_bridge.data.pairs import build_pairs
    from crt_bridge.data.synthetic import record_synthetic

    def make(specs, *, episodes: int, steps: int, size: int, seed: int = 0, **scene):
        root = tmp_path_factory.mktemp("pairs")
        record_synthetic(root / "clean", episodes=episodes, steps=steps, size=size, seed=seed, **scene)
        sets = []
        for index, spec in enumerate(specs):
            out = root / f"set{index}"
            build_pairs(root / "clean", out, spec=spec, seed=seed)
            sets.append(out)
        return sets

    return make


def data_args(sets) -> list[str]:
    """``--data A --data B ...`` for crt-train."""
    return [arg for path in sets for arg in ("--data", str(path))]

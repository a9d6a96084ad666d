"""Rebuilds the committed sample of the independent test sets that `test_shipped_models.py` scores.

    python models/tests/frames/make_sample.py [SAMPLE...]   # default: all; each needs its models/data sets

`metaworld` and `libero` are the first shipped CRTs' test sets (models/data/{mw128test,libero128test}-*,
128², Meta-World's camera pose) and the detectors' sample; `metaworld-near` is the ten-task policy's
test set from LeRobot's camera placement (models/data/mt10near-120test-*, 120²), the one the shipped
Meta-World CRT is judged on since it was trained on that view; `libero-demo` is the LIBERO-10
demonstrations' test set (models/data/libero-demo-128test-*, init states 35-49, both cameras,
128², the closed loop's fast render), the one the shipped LIBERO CRT is judged on.

For each benchmark and each of the paper's five corruptions, the same evenly spaced 6 pairs that
`crt-eval-restore --limit 6` scores (no choosing), copied with one `pairs.jsonl` per benchmark.
"""

import json
import shutil
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
SETS = {"metaworld": "mw128test", "libero": "libero128test", "metaworld-near": "mt10near-120test",
        "libero-demo": "libero-demo-128test"}
CORRUPTIONS = ("centered-square", "gaussian-noise_0.2", "horizontal-lines_0.2", "horizontal-lines_0.5", "water-drops")
PER_CORRUPTION = 6


def main(samples: list[str]) -> None:
    for benchmark in samples or SETS:
        prefix = SETS[benchmark]
        out = Path(__file__).parent / benchmark
        shutil.rmtree(out, ignore_errors=True)
        rows = []
        for corruption in CORRUPTIONS:
            src = REPO / "models/data" / f"{prefix}-{corruption}"
            entries = [json.loads(line) for line in (src / "pairs.jsonl").read_text().splitlines() if line]
            for i in np.linspace(0, len(entries) - 1, PER_CORRUPTION).round().astype(int):
                e = dict(entries[i])
                for key, sub in (("clean", "clean"), ("corrupted", f"corrupted/{corruption}")):
                    rel = Path(e[key]).relative_to(key)
                    dest = out / sub / rel
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src / e[key], dest)
                    e[key] = f"{sub}/{rel}"
                rows.append(e)
        (out / "pairs.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
        print(f"{out}: {len(rows)} pairs")


if __name__ == "__main__":
    main(sys.argv[1:])

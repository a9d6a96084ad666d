"""Scores every frame of a clean set with a detector and prints, per (task, episode, camera), the
episode's render-style draw, how many frames pass the threshold and the highest score.

    python score_clean_frames.py MODEL.onnx CLEAN_SET_DIR THRESHOLD
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
from PIL import Image

model, root, threshold = sys.argv[1], Path(sys.argv[2]), float(sys.argv[3])
session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
image_input = session.get_inputs()[0].name
episodes = {(e["task"], e["episode"]): e for e in map(json.loads, open(root / "episodes.jsonl"))}
scores: dict[tuple, list[float]] = {}
for row in map(json.loads, open(root / "index.jsonl")):
    pixels = np.asarray(Image.open(root / row["path"]).convert("RGB"), np.float32) / 255.0
    score = float(np.ravel(session.run(None, {image_input: pixels.transpose(2, 0, 1)[None]})[0])[0])
    scores.setdefault((row["task"], row["episode"], row["camera"]), []).append(score)
for key, values in sorted(scores.items()):
    style = episodes[key[:2]]["render_style"]
    flagged = sum(v > threshold for v in values)
    print(key, f"light {style['light_scale']:.2f}", "tint", style["tint"], f"{flagged}/{len(values)}", "max",
          f"{max(values):.3f}")

"""``crt-lerobot``: put the CRT inside a saved LeRobot policy, or take it out again.

    crt-lerobot insert --policy.path P --model M.onnx [--gate detect --detector D.onnx] --out DIR
    crt-lerobot remove --policy.path DIR [--out DIR2]

``insert`` copies the checkpoint (a folder, or a hub id resolved like ``--policy.path`` everywhere
else) to ``DIR`` and adds one ``CrtRestoreStep`` entry to its ``policy_preprocessor.json``: after
the batch and device steps, before normalisation. Its state file holds the model bytes; nothing
else in the checkpoint changes, so ``remove`` (which deletes the entry and that file) gives back
the files that went in. ``make_pre_post_processors(cfg, pretrained_path=DIR)`` and
``lerobot-eval --policy.path DIR`` load the result unchanged; the insert checks that it loads.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

PREPROCESSOR = "policy_preprocessor.json"
STATE_FILE = "policy_preprocessor_crt_restore.safetensors"
# Steps the CRT goes after: it wants batched tensors on the policy's device.
BEFORE_US = ("to_batch_processor", "device_processor")
# The step it goes before: normalisation would change the [0, 1] range the model takes.
AFTER_US = "normalizer_processor"


class InsertError(RuntimeError):
    """The checkpoint cannot take (or give up) the step; the message says why."""


def _name(entry: dict) -> str:
    return entry.get("registry_name") or entry.get("class", "").rsplit(".", 1)[-1]


def _is_ours(entry: dict) -> bool:
    from crt_bridge.restore.step import CLASS_PATH

    return entry.get("class") == CLASS_PATH


def insertion_index(steps: list[dict]) -> int:
    """Before the normaliser if there is one; else after the last batch/device step; else first."""
    names = [_name(entry) for entry in steps]
    if AFTER_US in names:
        return names.index(AFTER_US)
    after = [i for i, name in enumerate(names) if name in BEFORE_US]
    return after[-1] + 1 if after else 0


def _read_pipeline(folder: Path) -> dict:
    path = folder / PREPROCESSOR
    if not path.is_file():
        raise InsertError(f"{folder} has no {PREPROCESSOR}: save the policy's processors with it "
                          "(preprocessor.save_pretrained) before inserting the CRT")
    return json.loads(path.read_text())


def _write_pipeline(folder: Path, pipeline: dict) -> None:
    (folder / PREPROCESSOR).write_text(json.dumps(pipeline, indent=2))


def _image_features(folder: Path) -> list[str]:
    config = json.loads((folder / "config.json").read_text())
    return sorted(k for k, v in config.get("input_features", {}).items() if v.get("type") == "VISUAL")


def insert(policy: str, out: Path, *, model: Path, gate: str = "always", detector: Path | None = None,
           threshold: float | None = None, image_keys: list[str] | None = None, threads: int = 1) -> dict:
    """Writes the policy with the step to ``out``; returns the step's entry."""
    from safetensors.torch import save_file

    from crt_bridge.restore.step import CLASS_PATH, CrtRestoreStep
    from crt_bridge.vla.policy import resolve_checkpoint

    source = Path(resolve_checkpoint(policy))
    pipeline = _read_pipeline(source)
    if any(_is_ours(entry) for entry in pipeline["steps"]):
        raise InsertError(f"{source} already has a CrtRestoreStep: crt-lerobot remove it first")
    wanted = image_keys or _image_features(source)
    unknown = sorted(set(wanted) - set(_image_features(source)))
    if unknown:
        raise InsertError(f"the policy has no image inputs {unknown}; it has {_image_features(source)}")
    if not wanted:
        raise InsertError(f"{source}/config.json declares no VISUAL input: there is nothing to restore")
    step = CrtRestoreStep(model_path=str(model), gate=gate, detector_path=str(detector) if detector else None,
                          threshold=threshold, image_keys=image_keys, threads=threads)
    if out.exists() and any(out.iterdir()):
        raise InsertError(f"{out} exists and is not empty: give a new folder")
    shutil.copytree(source, out, dirs_exist_ok=True)
    entry = {"class": CLASS_PATH, "config": step.get_config(), "state_file": STATE_FILE}
    save_file(step.state_dict(), str(out / STATE_FILE))
    pipeline["steps"].insert(insertion_index(pipeline["steps"]), entry)
    _write_pipeline(out, pipeline)
    _check_loads(out)
    return entry


def remove(folder: Path, out: Path | None = None) -> int:
    """Takes every CrtRestoreStep out of ``folder`` (or of a copy at ``out``); returns how many."""
    pipeline = _read_pipeline(folder)
    ours = [entry for entry in pipeline["steps"] if _is_ours(entry)]
    if not ours:
        raise InsertError(f"{folder} has no CrtRestoreStep to remove")
    if out is not None:
        if out.exists() and any(out.iterdir()):
            raise InsertError(f"{out} exists and is not empty: give a new folder")
        shutil.copytree(folder, out, dirs_exist_ok=True)
        folder = out
    pipeline["steps"] = [entry for entry in pipeline["steps"] if not _is_ours(entry)]
    for entry in ours:
        if "state_file" in entry:
            (folder / entry["state_file"]).unlink(missing_ok=True)
    _write_pipeline(folder, pipeline)
    return len(ours)


def _check_loads(folder: Path) -> None:
    """Loads the written preprocessor through LeRobot's own loader, as a policy's user would."""
    from lerobot.processor import PolicyProcessorPipeline

    try:
        PolicyProcessorPipeline.from_pretrained(str(folder), config_filename=PREPROCESSOR)
    except Exception as err:  # noqa: BLE001 - whatever LeRobot raises, the checkpoint is unusable
        raise InsertError(f"{folder}/{PREPROCESSOR} does not load in LeRobot: {err}") from err


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-lerobot", description=__doc__.split("\n\n")[0])
    commands = p.add_subparsers(dest="command", required=True)
    add = commands.add_parser("insert", help="copy a policy with a CrtRestoreStep in its preprocessor")
    add.add_argument("--policy.path", dest="policy_path", required=True, help="a LeRobot policy folder or hub id")
    add.add_argument("--model", type=Path, required=True, help="the CRT generator (ONNX)")
    add.add_argument("--gate", choices=("always", "detect", "blend"), default="always")
    add.add_argument("--detector", type=Path, help="with --gate detect: the corruption detector (ONNX)")
    add.add_argument("--threshold", type=float,
                     help="with --gate detect (default: the detector's calibrated threshold, else 0.5)")
    add.add_argument("--image-key", dest="image_keys", action="append",
                     help="restore only this observation key (repeatable; default every VISUAL input)")
    add.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads")
    add.add_argument("--out", type=Path, required=True)
    take = commands.add_parser("remove", help="take the CrtRestoreStep out again")
    take.add_argument("--policy.path", dest="policy_path", type=Path, required=True)
    take.add_argument("--out", type=Path, help="write to a copy here (default: in place)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from crt_bridge.restore.contract import ContractError

    try:
        if args.command == "insert":
            entry = insert(args.policy_path, args.out, model=args.model, gate=args.gate, detector=args.detector,
                           threshold=args.threshold, image_keys=args.image_keys, threads=args.threads)
            config = entry["config"]
            print(f"crt-lerobot: {args.out}: CrtRestoreStep with {config['model_id']} "
                  f"(sha256 {config['model_sha256'][:16]}), gate {config['gate']}")
        else:
            count = remove(args.policy_path, args.out)
            print(f"crt-lerobot: removed {count} CrtRestoreStep from {args.out or args.policy_path}")
    except (InsertError, ContractError, ValueError) as err:
        print(f"crt-lerobot: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

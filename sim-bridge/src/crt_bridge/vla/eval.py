"""``crt-eval``: the closed-loop robustness evaluation, the paper's Table I measured on this bus.

    crt-eval --task button-press-topdown-v3 --task handle-press-v3 --task coffee-button-v3 \
        --episodes 10 --seed 0 --policy.path sim-bridge/checkpoints/metaworld-pixel \
        --model models/metaworld.onnx --size 128 --out results/metaworld

One loopback session, every node on it (each started unless it already answers on the bus):

    sim bridge (in this process) -robot/cam/raw-> corrupt-node -robot/cam/corrupted-> crt-node
        -robot/cam/restored-> crt-vla -robot/action-> sim bridge

For each condition (clean, clean+crt, then each corruption without and with restoration) it
reconfigures the *running* corrupt-node through its queryable (``robot/config/corrupt``, a
``crt.v1.CorruptionConfig``), points crt-vla at the condition's frame key (``robot/config/vla``),
and runs the same episodes: the same (seed, episode) gives the same scene and, for the same
corruption, the same corruption draws. Outputs in ``--out``: ``results.json`` (every episode, per
condition and task, hop chains seen, timings), ``table.md`` (Table I's layout, plus per task),
``table.png`` (bar plot), ``latency.md/json/png`` (per-hop latency from the hops the actions carry:
the frame's hops as crt-vla received it, plus crt-vla's own). ``results.json`` is rewritten after
every condition, and ``--resume`` skips the conditions already in it.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from crt_bridge import keys
from crt_bridge.bridge import Bridge, BridgeConfig
from crt_bridge.bus import DEFAULT_PORT, HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.latency import HopLatencies, write_report
from crt_bridge.latency import markdown as latency_markdown
from crt_bridge.logs import setup_logging
from crt_bridge.sim import make_simulator, resolve_tasks
from crt_bridge.vla.table import Condition, bar_plot, markdown_table, paper_conditions, success_rate
from crt_bridge.wire import CorruptionConfig

log = logging.getLogger("crt-eval")
REPO = Path(__file__).resolve().parents[4]
VLA_CONFIG = "robot/config/vla"
CRT_HEALTH = "robot/health/crt-node"


class EvalError(RuntimeError):
    pass


def query(session, key: str, payload: bytes | None = None, timeout: float = 2.0) -> bytes | None:
    """One reply's payload, or None when nobody answers; an error reply raises."""
    replies = session.get(key, payload=payload, timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise EvalError(f"{key} refused: {reply.err.payload.to_bytes().decode(errors='replace')}")
    return None


def wait_answer(session, key: str, process: subprocess.Popen | None, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if query(session, key, timeout=1.0) is not None:
            return
        if process is not None and process.poll() is not None:
            err = process.stderr.read() if process.stderr else ""
            raise EvalError(f"{what} exited with {process.returncode} before answering on {key}:\n{err[-2000:]}")
        time.sleep(0.3)
    raise EvalError(f"{what} did not answer on {key} within {timeout:.0f} s")


class Graph:
    """The nodes crt-eval needs; starts the ones that do not answer and stops only those."""

    def __init__(self, session, args):
        self.session = session
        self.args = args
        self.started: list[tuple[str, subprocess.Popen]] = []
        self.logs = args.out / "logs"

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        self.logs.mkdir(parents=True, exist_ok=True)
        stderr = (self.logs / f"{name}.log").open("w")
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": os.environ.get("HF_HUB_OFFLINE", "1")}
        process = subprocess.Popen(argv, stdout=stderr, stderr=subprocess.STDOUT, env=env)
        self.started.append((name, process))
        log.info("started %s (pid %d): %s", name, process.pid, " ".join(argv))
        return process

    def binary(self, name: str) -> str:
        path = Path(self.args.bin_dir) / name
        if not path.exists():
            raise EvalError(f"{path} is missing: build the Rust nodes (cargo build --workspace) or pass --bin-dir")
        return str(path)

    def ensure(self) -> None:
        a, bus = self.args, ["--zenoh-port", str(self.args.zenoh_port)]
        if query(self.session, keys.CONFIG_CORRUPT, timeout=1.0) is None:
            p = self._spawn("corrupt-node", [self.binary("corrupt-node"), "--corruption", "none", "--seed",
                                             str(a.corruption_seed), *bus])
            wait_answer(self.session, keys.CONFIG_CORRUPT, p, 30, "corrupt-node")
        if a.needs_crt and query(self.session, CRT_HEALTH, timeout=1.0) is None:
            if not Path(a.model).is_file():
                raise EvalError(f"CRT model {a.model} not found (train/export it, see models/README, or pass --model)")
            gate = []
            if a.gate == "detect":
                if not Path(a.detector).is_file():
                    raise EvalError(f"detector {a.detector} not found (see models/README, or pass --detector)")
                gate = ["--gate", "detect", "--detector", str(a.detector), "--threshold", str(a.threshold)]
            p = self._spawn("crt-node", [self.binary("crt-node"), "--model", str(a.model),
                                         "--threads", str(a.crt_threads), *gate, *bus])
            wait_answer(self.session, CRT_HEALTH, p, 60, "crt-node")
        if a.needs_crt:
            # A crt-node that was already running decides the gate: make sure it is the one asked for.
            health = json.loads(query(self.session, CRT_HEALTH, timeout=2.0) or b"{}")
            if health.get("gate", "always") != a.gate:
                raise EvalError(f"the running crt-node gates {health.get('gate')!r}, not {a.gate!r}: stop it or "
                                "run on another --zenoh-port")
        if query(self.session, VLA_CONFIG, timeout=1.0) is None:
            argv = [sys.executable, "-m", "crt_bridge.vla.node", "--policy.path", str(a.policy_path),
                    "--input-key", keys.CAM_RAW, *bus]
            if a.vla_record:
                argv += ["--record", str(a.out / "vla-frames.jsonl")]
            p = self._spawn("crt-vla", argv)
            wait_answer(self.session, VLA_CONFIG, p, 180, "crt-vla")

    def configure(self, condition: Condition) -> None:
        config = CorruptionConfig(spec=condition.corruption, seed=self.args.corruption_seed)
        reply = query(self.session, keys.CONFIG_CORRUPT, config.SerializeToString(), timeout=5.0)
        if reply is None:
            raise EvalError("corrupt-node stopped answering on robot/config/corrupt")
        got = CorruptionConfig.FromString(reply)
        reply = query(self.session, VLA_CONFIG, json.dumps({"input_key": condition.input_key}).encode(), timeout=5.0)
        if reply is None:
            raise EvalError("crt-vla stopped answering on robot/config/vla")
        if json.loads(reply)["input_key"] != condition.input_key:
            raise EvalError(f"crt-vla did not switch to {condition.input_key}")
        log.info("condition %s: corrupt-node %r seed %d, crt-vla on %s", condition.name, got.spec, got.seed,
                 condition.input_key)

    def stop(self) -> None:
        for name, process in reversed(self.started):
            if process.poll() is None:
                process.terminate()
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait(timeout=5)
            log.info("stopped %s (exit %s)", name, process.returncode)


class FrameGrabber:
    """Saves the frame of (episode, step) that the policy sees in a condition as a PNG, for the record."""

    def __init__(self, session, key: str, episode: int, step: int, path: Path):
        from crt_bridge.frames import frame_images
        from crt_bridge.validate import DEFAULT_LIMITS, Rejection, decode_frame

        def on_sample(sample) -> None:
            try:
                frame = decode_frame(sample.payload.to_bytes(), DEFAULT_LIMITS)
            except Rejection:
                return
            if frame.episode == episode and frame.step == step and not self.saved:
                from PIL import Image

                for camera, pixels in frame_images(frame).items():
                    Image.fromarray(pixels).save(path.with_name(f"{path.stem}-{camera}.png"))
                self.saved = True

        self.saved = False
        self._subscriber = session.declare_subscriber(key, on_sample)

    def close(self) -> None:
        self._subscriber.undeclare()


class RecordingActions:
    """The bridge's action subscriber, also feeding the per-hop latency and the hop chains seen."""

    def __init__(self, inner: LatestSubscriber):
        self.inner = inner
        self.latencies = HopLatencies(receiver="sim-bridge")
        self.chains: Counter = Counter()

    def recv(self, timeout=None):
        received = self.inner.recv(timeout=timeout)
        if received is not None:
            self.latencies.add(received.message.hops, received.recv_unix_ns)
            self.chains[">".join(hop.node for hop in received.message.hops)] += 1
        return received


def fill_shipped_models(args: argparse.Namespace, benchmark: str) -> None:
    """The benchmark's shipped CRT and detector where --model / --detector were not given."""
    shipped = "libero" if benchmark == "LIBERO-10" else "metaworld"
    args.model = args.model or str(REPO / f"models/{shipped}.onnx")
    args.detector = args.detector or str(REPO / f"models/detector-{shipped}.onnx")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", action="append", default=[], help="repeatable; bare names are Meta-World")
    p.add_argument("--benchmark", choices=["mt50", "libero_10"])
    p.add_argument("--episodes", type=int, default=10, help="per task")
    p.add_argument("--seed", type=int, default=0, help="scene seed (same episode set in every condition)")
    p.add_argument("--corruption-seed", type=int, default=0)
    p.add_argument("--corruption", action="append", help="default: the paper's five")
    p.add_argument("--conditions", default="all",
                   help="comma list of condition names (clean, clean+crt, water-drops, water-drops+crt, ...) or all")
    p.add_argument("--policy.path", dest="policy_path", default=str(REPO / "sim-bridge/checkpoints/metaworld-pixel"))
    p.add_argument("--model", help="CRT generator for crt-node (default: the shipped one for the benchmark, "
                   "models/metaworld.onnx or models/libero.onnx)")
    p.add_argument("--crt-threads", type=int, default=1)
    p.add_argument("--gate", choices=["always", "detect"], default="always",
                   help="crt-node's gate for the +crt conditions: restore every frame, or only what the detector flags")
    p.add_argument("--detector", help="with --gate detect (default: models/detector-metaworld.onnx or "
                   "models/detector-libero.onnx)")
    p.add_argument("--threshold", type=float, default=0.5, help="with --gate detect")
    p.add_argument("--gated-from", type=Path,
                   help="a crt-eval output folder run with --gate detect: its +crt rates become the table's gated row")
    p.add_argument("--size", type=int, default=128, help="camera side in pixels (the CRT's and the policy's)")
    p.add_argument("--camera", action="append")
    p.add_argument("--max-steps", type=int, help="cap per episode (default: the task's limit)")
    p.add_argument("--action-timeout-s", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("runs/eval"))
    p.add_argument("--resume", action="store_true", help="keep the conditions already in OUT/results.json")
    p.add_argument("--bin-dir", default=os.environ.get("CRT_BIN_DIR", str(REPO / "target/debug")))
    p.add_argument("--zenoh-port", type=int, default=int(os.environ.get("CRT_ZENOH_PORT", DEFAULT_PORT)))
    p.add_argument("--vla-record", action="store_true", help="crt-vla writes OUT/vla-frames.jsonl (hops per frame)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--label", default="crt_pixel", help="the model's name in the table")
    p.add_argument("--frames-step", type=int, default=None,
                   help="save the frame the policy sees at this step of each condition's first episode (OUT/frames/)")
    p.add_argument("--merge", type=Path, nargs="+", metavar="DIR",
                   help="only merge these crt-eval output folders (same conditions, disjoint tasks) into --out")
    return p


def select_conditions(args) -> list[Condition]:
    conditions = paper_conditions(args.corruption)
    if args.conditions != "all":
        wanted = [name.strip() for name in args.conditions.split(",") if name.strip()]
        known = {c.name: c for c in conditions}
        unknown = [name for name in wanted if name not in known]
        if unknown:
            raise EvalError(f"unknown condition(s) {unknown}; known: {', '.join(known)}")
        conditions = [known[name] for name in wanted]
    return conditions


def progress(total: int, disabled: bool):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    if tqdm is None or disabled:
        class Plain:
            def __init__(self):
                self.n = 0

            def update(self, k=1):
                self.n += k
                print(f"crt-eval: {self.n}/{total} episodes", file=sys.stderr, flush=True)

            def set_postfix_str(self, _):
                pass

            def close(self):
                pass
        return Plain()
    return tqdm(total=total, unit="ep", dynamic_ncols=True)


def gated_rates(folder: Path | None) -> dict[str, float | None] | None:
    """The ``+crt`` success rates of a run made with ``--gate detect``."""
    if folder is None:
        return None
    run = json.loads((folder / "results.json").read_text())
    if run.get("gate") != "detect":
        raise EvalError(f"{folder}/results.json was not run with --gate detect")
    return {c["name"]: c["success_rate"] for c in run["conditions"] if c["restored"]}


def write_outputs(out: Path, results: dict, latencies: HopLatencies, benchmark: str, label: str,
                  gated_from: Path | None = None) -> str:
    rates = {c["name"]: c["success_rate"] for c in results["conditions"]}
    table = markdown_table(rates, benchmark=benchmark, model=label, gated=gated_rates(gated_from))
    per_task = []
    for task in results["tasks"]:
        task_rates = {c["name"]: c["per_task"].get(task) for c in results["conditions"]}
        per_task.append(f"### {task}\n\n" + markdown_table(task_rates, benchmark=benchmark, model=label))
    conditions = "\n".join(
        f"| {c['name']} | {c['input_key']} | {c['success_rate']:.1f}% | {c['episodes_run']} | {c['timeouts']} | "
        f"{c['steps_per_s']:.1f} |" for c in results["conditions"]
    )
    text = (
        f"## Table I on this bus ({benchmark})\n\n{table}\n"
        f"SR = success rate over {results['episodes_per_task']} episodes x {len(results['tasks'])} tasks "
        f"(seed {results['seed']}); Δ relative to the clean baseline without restoration.\n\n"
        "| condition | policy input | SR | episodes | lockstep timeouts | steps/s |\n|---|---|---:|---:|---:|---:|\n"
        f"{conditions}\n\n## Per task\n\n" + "\n".join(per_task)
    )
    (out / "table.md").write_text(text)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    bar_plot(rates, out / "table.png", title=f"{label} on {benchmark}: clean / corrupted / restored")
    if latencies.messages:
        write_report(latencies, out)
    return table


def merge(folders: list[Path], out: Path, label: str, gated_from: Path | None = None) -> int:
    """One results.json/table from several runs of the same conditions over disjoint tasks (e.g. one
    crt-eval per task in parallel, each on its own bus)."""
    runs = [json.loads((folder / "results.json").read_text()) for folder in folders]
    names = [c["name"] for c in runs[0]["conditions"]]
    if any([c["name"] for c in run["conditions"]] != names for run in runs):
        print("crt-eval --merge: the runs do not have the same conditions", file=sys.stderr)
        return 2
    merged = {**runs[0], "command": [run["command"] for run in runs],
              "tasks": [t for run in runs for t in run["tasks"]], "conditions": []}
    for i in range(len(names)):
        parts = [run["conditions"][i] for run in runs]
        episodes = [e for part in parts for e in part["episodes"]]
        wall, steps = sum(p["wall_s"] for p in parts), sum(p["steps"] for p in parts)
        chains: Counter = Counter()
        for part in parts:
            chains.update(part["hop_chains"])
        merged["conditions"].append({
            **parts[0], "success_rate": success_rate(episodes), "episodes": episodes,
            "per_task": {k: v for p in parts for k, v in p["per_task"].items()}, "episodes_run": len(episodes),
            "timeouts": sum(p["timeouts"] for p in parts), "steps": steps, "wall_s": wall,
            "steps_per_s": steps / wall if wall else 0.0, "hop_chains": dict(chains),
            "latency": [row for p in parts for row in p["latency"]],
        })
    out.mkdir(parents=True, exist_ok=True)
    benchmark = "LIBERO-10" if merged["tasks"][0].startswith("libero_10/") else "Meta-World"
    print(write_outputs(out, merged, HopLatencies(), benchmark, label, gated_from))
    # Per-hop latency stays per run (each had its own bus and its own share of the CPU).
    sections = [f"## {folder.name} ({', '.join(run['tasks'])})\n\n" + (folder / "latency.md").read_text()
                for folder, run in zip(folders, runs, strict=True) if (folder / "latency.md").exists()]
    (out / "latency.md").write_text("# Per-hop latency, per run\n\n" + "\n".join(sections))
    gallery(folders, names, out / "frames.png")
    return 0


def gallery(folders: list[Path], names: list[str], path: Path) -> None:
    """One row per run, one column per condition: the frame each policy saw (``--frames-step``)."""
    from PIL import Image, ImageDraw

    rows = [[folder / "frames" / f"{name.replace(':', '_')}-corner2.png" for name in names] for folder in folders]
    if not any(p.exists() for row in rows for p in row):
        return
    side, label = 120, 14
    sheet = Image.new("RGB", (side * len(names), (side + label) * len(rows) + label), "white")
    draw = ImageDraw.Draw(sheet)
    for c, name in enumerate(names):
        draw.text((c * side + 2, 1), name.replace("horizontal-lines", "lines").replace("gaussian-noise", "noise"),
                  fill="black")
    for r, row in enumerate(rows):
        for c, frame in enumerate(row):
            if frame.exists():
                sheet.paste(Image.open(frame).resize((side, side)), (c * side, label + r * (side + label)))
        draw.text((2, label + r * (side + label) + side), folders[r].name, fill="black")
    sheet.save(path)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(log.name)
    # A terminated evaluation still stops the nodes it started (the finally below).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if args.merge:
        return merge(args.merge, args.out, args.label, args.gated_from)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        tasks = resolve_tasks(args.task, args.benchmark)
        conditions = select_conditions(args)
        if args.episodes < 1:
            raise EvalError("--episodes must be at least 1")
    except (ValueError, EvalError) as err:
        print(f"crt-eval: {err}", file=sys.stderr)
        return 2
    args.needs_crt = any(c.restored for c in conditions)
    args.out.mkdir(parents=True, exist_ok=True)
    benchmark = "LIBERO-10" if tasks[0].startswith("libero_10/") else "Meta-World"
    fill_shipped_models(args, benchmark)
    results = {"command": " ".join(["crt-eval", *(argv if argv is not None else sys.argv[1:])]),
               "tasks": tasks, "episodes_per_task": args.episodes, "seed": args.seed,
               "corruption_seed": args.corruption_seed, "size": args.size, "policy": str(args.policy_path),
               "model": str(args.model), "gate": args.gate,
               "detector": str(args.detector) if args.gate == "detect" else None,
               "started_unix_ns": now_unix_ns(), "conditions": []}
    done: dict[str, dict] = {}
    if args.resume and (args.out / "results.json").exists():
        done = {c["name"]: c for c in json.loads((args.out / "results.json").read_text())["conditions"]}

    session = open_session(port=args.zenoh_port)
    graph = Graph(session, args)
    total_latency = HopLatencies(receiver="sim-bridge")
    sims = {}
    try:
        graph.ensure()
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions = RecordingActions(LatestSubscriber.actions(session, keys.ACTION))
        if not frames.wait_for_subscriber(30):
            raise EvalError("nobody subscribes robot/cam/raw (corrupt-node?)")
        config = BridgeConfig(action_timeout_s=args.action_timeout_s, max_steps=args.max_steps)
        bar = progress(len(conditions) * len(tasks) * args.episodes, args.no_progress)
        for condition in conditions:
            if condition.name in done:
                results["conditions"].append(done[condition.name])
                bar.update(len(tasks) * args.episodes)
                continue
            graph.configure(condition)
            grabber = None
            if args.frames_step is not None:
                (args.out / "frames").mkdir(exist_ok=True)
                grabber = FrameGrabber(session, condition.input_key, 0, args.frames_step,
                                       args.out / "frames" / f"{condition.name.replace(':', '_')}.png")
            time.sleep(0.5)  # let the re-declared subscriber meet the publishers
            actions.latencies, actions.chains = HopLatencies(receiver="sim-bridge"), Counter()
            episodes, started = [], time.monotonic()
            for t_index, task in enumerate(tasks):
                if task not in sims:
                    sims[task] = make_simulator(task, seed=args.seed, width=args.size, height=args.size,
                                                cameras=args.camera)
                bridge = Bridge(sims[task], frames, actions, args.seed, config)
                for e in range(args.episodes):
                    # Episode ids run on across tasks (as crt-sim numbers them), the same in every condition.
                    result = bridge.run_episode(t_index * args.episodes + e)
                    episodes.append(json.loads(result.to_json()))
                    bar.update(1)
                    bar.set_postfix_str(f"{condition.name} SR {success_rate(episodes):.0f}%")
            if grabber is not None:
                grabber.close()
            wall = time.monotonic() - started
            steps = sum(e["steps"] for e in episodes)
            for segment, values in actions.latencies.samples.items():
                for value in values:
                    total_latency._add(segment, int(value * 1e6))
            total_latency.messages += actions.latencies.messages
            results["conditions"].append({
                "name": condition.name, "corruption": condition.corruption, "restored": condition.restored,
                "input_key": condition.input_key, "success_rate": success_rate(episodes),
                "per_task": {task: success_rate([e for e in episodes if e["task"] == task]) for task in tasks},
                "episodes_run": len(episodes), "timeouts": sum(e["timeouts"] for e in episodes),
                "steps": steps, "wall_s": round(wall, 1), "steps_per_s": steps / wall if wall else 0.0,
                "hop_chains": dict(actions.chains), "latency": actions.latencies.summary(), "episodes": episodes,
            })
            write_outputs(args.out, results, total_latency, benchmark, args.label, args.gated_from)
        bar.close()
    except EvalError as err:
        print(f"crt-eval: {err}", file=sys.stderr)
        return 1
    finally:
        for sim in sims.values():
            sim.close()
        graph.stop()
        session.close()
    table = write_outputs(args.out, results, total_latency, benchmark, args.label)
    print(table)
    if total_latency.messages:
        print(latency_markdown(total_latency.summary()))
    print(f"crt-eval: results in {args.out}/ (results.json, table.md, table.png, latency.md)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

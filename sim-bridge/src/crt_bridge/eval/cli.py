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

The rooms: :mod:`~crt_bridge.eval.graph` (the nodes), :mod:`~crt_bridge.eval.run` (one condition's
episodes), :mod:`~crt_bridge.eval.outputs` (what the folder holds), :mod:`~crt_bridge.eval.table`
(Table I from episode results); this module is the command line.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from pathlib import Path

from crt_bridge.bus import DEFAULT_PORT, HopPublisher, LatestSubscriber, keys, now_unix_ns, open_session
from crt_bridge.bus.hops import HopLatencies
from crt_bridge.bus.hops import markdown as latency_markdown
from crt_bridge.bus.session import frame_pool
from crt_bridge.eval.graph import EvalError, Graph, GraphPlan
from crt_bridge.eval.outputs import merge, write_outputs
from crt_bridge.eval.restorer import RestorerTally, totals
from crt_bridge.eval.run import ConditionRunner, Episodes, FrameGrabber, RecordingActions
from crt_bridge.eval.table import Condition, paper_conditions, success_rate
from crt_bridge.logs import setup_logging
from crt_bridge.restore.restorer import DEFAULT_THRESHOLD, detect_threshold
from crt_bridge.sim import is_libero, resolve_tasks
from crt_bridge.sim.bridge import BridgeConfig
from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS, DEFAULT_PLACEMENT
from crt_bridge.sim.seeds import purpose_of

log = logging.getLogger("crt-eval")
REPO = Path(__file__).resolve().parents[4]


def shipped_models(args: argparse.Namespace, benchmark: str) -> tuple[Path, Path]:
    """The CRT and detector to use: --model / --detector, else the benchmark's shipped ones."""
    shipped = "libero" if benchmark == "LIBERO-10" else "metaworld"
    model = Path(args.model) if args.model else REPO / f"models/{shipped}.onnx"
    detector = Path(args.detector) if args.detector else REPO / f"models/detector-{shipped}.onnx"
    return model, detector


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--protocol", type=Path, help="run a protocol file (eval/protocols/*.toml): its tasks, scenes, "
                   "step cap, conditions, policy and CRT; OUT/episodes.jsonl is appended to and resumed")
    p.add_argument("--shard", metavar="I/N", help="with --protocol: run shard I's share of the conditions "
                   "first, beside the other N-1 shards (each on its own --zenoh-port, all with the same --out), "
                   "then help with their unfinished episodes")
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
    p.add_argument("--gate", choices=["always", "detect", "blend"], default="always",
                   help="crt-node's gate for the +crt conditions: restore every frame, only what the detector flags, "
                   "or blend by the model's own mask")
    p.add_argument("--detector", help="with --gate detect (default: models/detector-metaworld.onnx or "
                   "models/detector-libero.onnx)")
    p.add_argument("--threshold", type=float,
                   help="with --gate detect (default: the detector's calibrated threshold, else 0.5)")
    p.add_argument("--gated-from", type=Path,
                   help="a crt-eval output folder run with --gate detect: its +crt rates become the table's gated row")
    p.add_argument("--size", type=int, default=128, help="camera side in pixels (the CRT's and the policy's)")
    p.add_argument("--camera", action="append")
    p.add_argument("--camera-placement", choices=sorted(CAMERA_PLACEMENTS),
                   help="Meta-World: the XML's camera poses (default) or LeRobot's corner2, nearer the table; the "
                   "policy's demonstrations must have had the same")
    p.add_argument("--max-steps", type=int, help="cap per episode (default: the task's limit)")
    p.add_argument("--action-timeout-s", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("runs/eval"))
    p.add_argument("--resume", action="store_true", help="keep the conditions already in OUT/results.json")
    p.add_argument("--bin-dir", help="where the Rust nodes are (default: as crt_bridge.binaries finds them)")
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


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(log.name)
    # A terminated evaluation still stops the nodes it started (the finally in evaluate()).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        if args.merge:
            print(merge(args.merge, args.out, args.label, args.gated_from))
            return 0
        if args.protocol:
            return run_protocol_command(args)
        if args.shard:
            raise EvalError("--shard splits a protocol run: give it with --protocol")
        tasks = resolve_tasks(args.task, args.benchmark)
        conditions = select_conditions(args)
        if args.episodes < 1:
            raise EvalError("--episodes must be at least 1")
        if any(map(is_libero, tasks)):
            purpose_of(args.seed)  # LIBERO's init states come from the seed's range: refuse a seed in none
        from crt_bridge.eval.protocol_run import check_policy_view

        check_policy_view(Path(args.policy_path), args.camera_placement or DEFAULT_PLACEMENT)
    except (ValueError, EvalError) as err:
        print(f"crt-eval: {err}", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        table, latencies = evaluate(args, argv, tasks, conditions)
    except EvalError as err:
        print(f"crt-eval: {err}", file=sys.stderr)
        return 1
    print(table)
    if latencies.messages:
        print(latency_markdown(latencies.summary()))
    print(f"crt-eval: results in {args.out}/ (results.json, table.md, table.png, latency.md)")
    return 0


def run_protocol_command(args) -> int:
    """``--protocol FILE``: everything comes from the file; only where the nodes are is ours."""
    from crt_bridge.eval.protocol import ProtocolError, load
    from crt_bridge.eval.protocol_run import Shard, run_protocol

    try:
        protocol = load(args.protocol)
        shard = Shard.parse(args.shard) if args.shard else Shard()
    except (ProtocolError, ValueError) as err:
        print(f"crt-eval: {err}", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    total = len(protocol.conditions()) * len(protocol.episodes())
    bar = progress(total, args.no_progress)
    try:
        results = run_protocol(protocol, args.out, zenoh_port=args.zenoh_port, bin_dir=args.bin_dir,
                               crt_threads=args.crt_threads, action_timeout_s=args.action_timeout_s, shard=shard,
                               on_episode=lambda name, done: (bar.update(done - bar.n), bar.set_postfix_str(name)))
    except EvalError as err:
        print(f"crt-eval: {err}", file=sys.stderr)
        return 1
    finally:
        bar.close()
    print((args.out / "table.md").read_text())
    print(f"crt-eval: {results['episodes']} of {total} episodes in {args.out}/ (episodes.jsonl, results.json, "
          "table.md, table.png)")
    return 0


def evaluate(args, argv, tasks: list[str], conditions: list[Condition]) -> tuple[str, HopLatencies]:
    """Runs every condition not already in ``OUT/results.json`` (with ``--resume``), rewriting the
    outputs after each; returns the table and the whole run's per-hop latency."""
    args.out.mkdir(parents=True, exist_ok=True)
    benchmark = "LIBERO-10" if is_libero(tasks[0]) else "Meta-World"
    model, detector = shipped_models(args, benchmark)
    threshold = args.threshold
    if threshold is None:
        threshold = detect_threshold(detector) if args.gate == "detect" else DEFAULT_THRESHOLD
    plan = GraphPlan(
        zenoh_port=args.zenoh_port, corruption_seed=args.corruption_seed,
        needs_crt=any(c.restored for c in conditions), model=model, gate=args.gate,
        detector=detector if args.gate == "detect" else None, threshold=threshold,
        crt_threads=args.crt_threads, policy_path=Path(args.policy_path), bin_dir=args.bin_dir,
        logs=args.out / "logs", vla_record=args.out / "vla-frames.jsonl" if args.vla_record else None,
    )
    results = {"command": " ".join(["crt-eval", *(argv if argv is not None else sys.argv[1:])]),
               "tasks": tasks, "episodes_per_task": args.episodes, "seed": args.seed,
               "corruption_seed": args.corruption_seed, "size": args.size,
               "camera_placement": args.camera_placement or DEFAULT_PLACEMENT, "policy": str(args.policy_path),
               "model": str(model), "gate": args.gate, "detector": str(detector) if args.gate == "detect" else None,
               "started_unix_ns": now_unix_ns(), "conditions": []}
    done: dict[str, dict] = {}
    if args.resume and (args.out / "results.json").exists():
        done = {c["name"]: c for c in json.loads((args.out / "results.json").read_text())["conditions"]}

    session = open_session(port=args.zenoh_port)
    graph = Graph(session, plan)
    total_latency = HopLatencies(receiver="sim-bridge")
    runner = None
    try:
        graph.ensure()
        results["nodes"] = graph.identities()
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge", shm=frame_pool())
        actions = RecordingActions(LatestSubscriber.actions(session, keys.ACTION))
        if not frames.wait_for_subscriber(30):
            raise EvalError("nobody subscribes robot/cam/raw (corrupt-node?)")
        bar = progress(len(conditions) * len(tasks) * args.episodes, args.no_progress)

        def on_episode(condition: Condition, finished: list[dict]) -> None:
            bar.update(1)
            bar.set_postfix_str(f"{condition.name} SR {success_rate(finished):.0f}%")

        episodes = Episodes(tasks=tasks, per_task=args.episodes, seed=args.seed, size=args.size, cameras=args.camera,
                            bridge=BridgeConfig(action_timeout_s=args.action_timeout_s, max_steps=args.max_steps),
                            camera_placement=args.camera_placement)
        tally = RestorerTally(session, crt_node=graph.plan.needs_crt)
        runner = ConditionRunner(frames, actions, episodes, on_episode, tally)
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
            try:
                runner.warm_up()
            except TimeoutError as err:
                raise EvalError(f"{condition.name}: {err}") from err
            record = runner.run(condition)
            if grabber is not None:
                grabber.close()
            total_latency.absorb(actions.latencies)
            results["conditions"].append(record)
            results.update(totals(results["conditions"]))
            write_outputs(args.out, results, total_latency, benchmark, args.label, args.gated_from)
        bar.close()
    finally:
        if runner is not None:
            runner.close()
        graph.stop()
        session.close()
    table = write_outputs(args.out, results, total_latency, benchmark, args.label, args.gated_from)
    return table, total_latency


if __name__ == "__main__":
    sys.exit(main())

"""One condition's episodes through the graph, lockstep, and the record they leave.

The same (seed, episode) gives the same scene in every condition, and for the same corruption the
same draws: episode ids run on across tasks (as ``crt-sim`` numbers them), identical in every
condition, so conditions are paired episode by episode. A LIBERO task's episodes start from the
init states of the seed's range (:func:`crt_bridge.sim.seeds.libero_scene`): ``--seed 500`` runs
the dev init states, as a dev protocol does, never a training one.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from crt_bridge.bus import LatestSubscriber
from crt_bridge.bus.frames import frame_images
from crt_bridge.bus.hops import HopLatencies
from crt_bridge.bus.validate import DEFAULT_LIMITS, Rejection, decode_frame
from crt_bridge.eval.restorer import RestorerTally, totals
from crt_bridge.eval.table import Condition, success_rate
from crt_bridge.sim import is_libero, make_simulator
from crt_bridge.sim.bridge import Bridge, BridgeConfig
from crt_bridge.sim.seeds import libero_scene, purpose_of


class RecordingActions:
    """The bridge's action subscriber, also feeding the per-hop latency and the hop chains seen."""

    def __init__(self, inner: LatestSubscriber):
        self.inner = inner
        self.restart()

    def restart(self) -> None:
        """Fresh latency and hop-chain tallies (one per condition)."""
        self.latencies = HopLatencies(receiver="sim-bridge")
        self.chains: Counter = Counter()

    def recv(self, timeout=None):
        received = self.inner.recv(timeout=timeout)
        if received is not None:
            self.latencies.add(received.message.hops, received.recv_unix_ns)
            self.chains[">".join(hop.node for hop in received.message.hops)] += 1
        return received


class FrameGrabber:
    """Saves the frame of (episode, step) that the policy sees in a condition as a PNG, for the record."""

    def __init__(self, session, key: str, episode: int, step: int, path: Path):
        self.saved = False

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

        self._subscriber = session.declare_subscriber(key, on_sample)

    def close(self) -> None:
        self._subscriber.undeclare()


@dataclass(frozen=True)
class Episodes:
    """Which episodes every condition runs, and how each is simulated."""

    tasks: list[str]
    per_task: int
    seed: int
    size: int
    cameras: list[str] | None
    bridge: BridgeConfig
    camera_placement: str | None = None  # Meta-World (crt_bridge.sim.camera_placements); None: the XML's

    def scene(self, task: str, index: int) -> tuple[int, int] | None:
        """The scene of a task's ``index``-th episode: LIBERO's from the seed's range of init states;
        None for Meta-World, whose (seed, episode) is the scene."""
        if not is_libero(task):
            return None
        return libero_scene(purpose_of(self.seed), self.seed, index)


class ConditionRunner:
    """Runs the episodes of one condition after another; the simulators stay open across them."""

    def __init__(self, frames, actions: RecordingActions, episodes: Episodes, on_episode=None,
                 restorer: RestorerTally | None = None):
        self.frames = frames
        self.actions = actions
        self.episodes = episodes
        self.on_episode = on_episode or (lambda condition, finished: None)
        # crt-vla's restorer losses and returns, per episode (none recorded without it).
        self.restorer = restorer
        self._sims: dict = {}

    def _bridge(self, task: str) -> Bridge:
        plan = self.episodes
        if task not in self._sims:
            self._sims[task] = make_simulator(task, seed=plan.seed, width=plan.size, height=plan.size,
                                              cameras=plan.cameras, camera_placement=plan.camera_placement)
        return Bridge(self._sims[task], self.frames, self.actions, plan.seed, plan.bridge)

    def warm_up(self) -> None:
        """Until a frame has gone round the loop under the condition just configured."""
        self._bridge(self.episodes.tasks[0]).warm_up()

    def run(self, condition: Condition) -> dict:
        """Every episode of ``condition``; returns its record for results.json."""
        plan = self.episodes
        self.actions.restart()
        finished, started = [], time.monotonic()
        if self.restorer is not None:
            self.restorer.start()
        for t_index, task in enumerate(plan.tasks):
            bridge = self._bridge(task)
            for e in range(plan.per_task):
                episode = t_index * plan.per_task + e
                result = json.loads(bridge.run_episode(episode, plan.scene(task, e)).to_json())
                if self.restorer is not None:
                    result.update(self.restorer.episode())
                finished.append(result)
                self.on_episode(condition, finished)
        wall = time.monotonic() - started
        steps = sum(e["steps"] for e in finished)
        return {
            "name": condition.name, "corruption": condition.corruption, "restored": condition.restored,
            "input_key": condition.input_key, "success_rate": success_rate(finished),
            "per_task": {task: success_rate([e for e in finished if e["task"] == task]) for task in plan.tasks},
            "episodes_run": len(finished), "timeouts": sum(e["timeouts"] for e in finished),
            "steps": steps, "wall_s": round(wall, 1), "steps_per_s": steps / wall if wall else 0.0,
            "hop_chains": dict(self.actions.chains), "latency": self.actions.latencies.summary(),
            **totals(finished), "episodes": finished,
        }

    def close(self) -> None:
        for sim in self._sims.values():
            sim.close()
        self._sims.clear()

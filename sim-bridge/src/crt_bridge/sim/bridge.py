"""The simulator bridge loop: frames out on ``robot/cam/raw``, actions in on ``robot/action``.

Simulator-agnostic: it drives any :class:`~crt_bridge.sim.Simulator`.

- **Lockstep** (default, for evaluation): publish step ``t``, wait up to ``action_timeout_s`` for
  the Action with this episode and step ``t``, apply it, publish ``t + 1``. Actions for other
  steps are discarded and counted (``stale_actions``). A missing action is counted in
  ``timeouts``; then the episode either ends (``on_timeout="end"``) or goes on with the zero
  action (``on_timeout="continue"``, the default). Nothing waits forever.
- **Real time**: publish at ``rate_hz`` whether or not actions come; each tick applies the newest
  action of this episode received since the last tick (zero when none came, counted in
  ``timeouts``; another episode's is stale). Recorded per episode: ticks that started after their
  deadline (``late_ticks``: missed control periods, the simulator or the machine too slow for the
  rate) and the applied actions' age, in steps (the step applied minus the step whose frame the
  action answers) and in ms (that frame's publication to the action's application).

Episodes end on success, on the simulator's time limit, or at ``max_steps``.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns
from crt_bridge.bus.frames import build_frame
from crt_bridge.sim import Observation, Simulator

log = logging.getLogger(__name__)

# The episode id of warm-up frames: far above any run's episode ids.
WARM_UP_EPISODE = 2**62

NODE = "sim-bridge"


@dataclass(frozen=True)
class BridgeConfig:
    mode: str = "lockstep"
    action_timeout_s: float = 5.0
    on_timeout: str = "continue"
    rate_hz: float = 20.0
    max_steps: int | None = None
    end_on_success: bool = True

    def __post_init__(self):
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        if self.on_timeout not in ("continue", "end"):
            raise ValueError(f"on_timeout must be 'continue' or 'end', got {self.on_timeout!r}")
        if self.action_timeout_s <= 0 or self.rate_hz <= 0:
            raise ValueError("action_timeout_s and rate_hz must be positive")


@dataclass
class EpisodeResult:
    task: str
    episode: int
    seed: int
    success: bool
    steps: int
    timeouts: int
    stale_actions: int
    mode: str
    wall_s: float
    steps_per_s: float
    # Why the episode ended: success, time_limit, max_steps, timeout.
    ended_by: str
    # Real time only: missed control periods and the applied actions' age (None without actions).
    late_ticks: int = 0
    action_age_steps_p50: float | None = None
    action_age_steps_max: int | None = None
    action_age_ms_p50: float | None = None
    action_age_ms_max: float | None = None
    # How many of the task's goal predicates held at the end, of how many (None where the task has
    # one success test): how far a failed episode got.
    goals_met: int | None = None
    goals: int | None = None

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


class ActionAges:
    """Real time: how old each applied action was, in steps and in ms since its frame went out.
    Publication times are kept for the last ``window`` steps only (bounded)."""

    def __init__(self, window: int = 256):
        self._published: dict[int, float] = {}
        self._window = window
        self.steps: list[int] = []
        self.ms: list[float] = []

    def published(self, step: int) -> None:
        self._published[step] = time.monotonic()
        self._published.pop(step - self._window, None)

    def applied(self, step: int, answered: int) -> None:
        self.steps.append(step - answered)
        if answered in self._published:
            self.ms.append((time.monotonic() - self._published[answered]) * 1000.0)

    def summary(self) -> dict:
        if not self.steps:
            return {}
        ms = {"action_age_ms_p50": round(float(np.median(self.ms)), 2), "action_age_ms_max": round(max(self.ms), 2)} \
            if self.ms else {}
        return {"action_age_steps_p50": float(np.median(self.steps)), "action_age_steps_max": max(self.steps)} | ms


class Bridge:
    def __init__(
        self, sim: Simulator, frames: HopPublisher, actions: LatestSubscriber, seed: int, config: BridgeConfig
    ):
        self.sim = sim
        self.frames = frames
        self.actions = actions
        self.seed = seed
        self.config = config
        # What the last reset reported about its scene (e.g. Meta-World's object placement).
        self.initial_info: dict = {}

    def _publish(self, obs: Observation, episode: int, step: int) -> None:
        frame = build_frame(
            task=self.sim.task,
            instruction=self.sim.instruction,
            episode=episode,
            step=step,
            seed=self.seed,
            images=obs.images,
            state=obs.state,
        )
        # The bridge is the source: its "receive" time is when the simulator produced the frame.
        self.frames.publish(frame, obs.produced_unix_ns or now_unix_ns())

    def _action_vector(self, values) -> np.ndarray | None:
        vector = np.asarray(values, dtype=np.float32)
        if vector.shape != (self.sim.action_dim,) or not np.all(np.isfinite(vector)):
            log.warning("ignoring action of shape %s (need %d finite floats)", vector.shape, self.sim.action_dim)
            return None
        return vector

    def _wait_action(self, episode: int, step: int) -> tuple[np.ndarray | None, int]:
        """The action for (episode, step), or None after the timeout; plus how many stale ones came."""
        deadline = time.monotonic() + self.config.action_timeout_s
        stale = 0
        while (remaining := deadline - time.monotonic()) > 0:
            received = self.actions.recv(timeout=remaining)
            if received is None:
                break
            action = received.message
            if action.episode != episode or action.step != step:
                stale += 1
                continue
            vector = self._action_vector(action.action)
            if vector is None:
                stale += 1
                continue
            return vector, stale
        return None, stale

    def warm_up(self, patience: float = 30.0, retry_s: float = 0.5) -> int:
        """Returns once a frame has gone round the whole loop (this bridge -> every node -> the
        policy -> this bridge), so every link of the graph is routed: after a reconfiguration, a
        node's new subscriber may not have met its publisher yet, and a lost first frame would cost
        the episode a lockstep timeout. Publishes the reset frame of a reserved episode id (never
        a real one) again every ``retry_s``; returns how many were sent."""
        obs = self.sim.reset(WARM_UP_EPISODE)
        deadline = time.monotonic() + patience
        sent = 0
        while time.monotonic() < deadline:
            self._publish(obs, WARM_UP_EPISODE, sent)
            sent += 1
            answer_by = min(deadline, time.monotonic() + retry_s)
            while (remaining := answer_by - time.monotonic()) > 0:
                received = self.actions.recv(timeout=remaining)
                if received is not None and received.message.episode == WARM_UP_EPISODE:
                    return sent
        raise TimeoutError(f"no action came back for any of {sent} warm-up frames in {patience:.0f} s: "
                           "a node of the loop is missing or not subscribed")

    def run_episode(self, episode: int, scene: tuple[int, int] | None = None) -> EpisodeResult:
        config = self.config
        max_steps = min(config.max_steps or self.sim.max_steps, self.sim.max_steps)
        zero = np.zeros(self.sim.action_dim, dtype=np.float32)
        obs = self.sim.reset(episode, scene)
        self.initial_info = dict(obs.info)
        steps = timeouts = stale = 0
        success = False
        ended_by = "max_steps"
        started = time.monotonic()
        period = 1.0 / config.rate_hz
        next_tick = started
        ages = ActionAges()
        late_ticks = 0
        while steps < max_steps:
            self._publish(obs, episode, steps)
            ages.published(steps)
            if config.mode == "lockstep":
                action, stale_here = self._wait_action(episode, steps)
                stale += stale_here
                if action is None:
                    timeouts += 1
                    log.warning("episode %d step %d: no action within %.2f s", episode, steps, config.action_timeout_s)
                    if config.on_timeout == "end":
                        ended_by = "timeout"
                        break
                    action = zero
            else:
                # Collect actions until the next camera tick; the newest valid one is applied.
                scheduled, now = next_tick + period, time.monotonic()
                if now > scheduled:
                    late_ticks += 1  # this tick's frame went out after its deadline
                next_tick = max(scheduled, now)
                action, answered = None, None
                while True:
                    # A late tick has no time left to wait, but still takes the action already there.
                    remaining = next_tick - time.monotonic()
                    received = self.actions.recv(timeout=max(remaining, 0.0))
                    if received is None:
                        break
                    message = received.message
                    vector = self._action_vector(message.action) if message.episode == episode else None
                    if vector is None:
                        stale += 1
                    else:
                        action, answered = vector, message.step
                    if remaining <= 0:
                        break
                if action is None:
                    timeouts += 1
                    action = zero
                else:
                    ages.applied(steps, answered)
            obs = self.sim.step(action)
            steps += 1
            if obs.success:
                success = True
                if config.end_on_success:
                    ended_by = "success"
                    break
            if obs.truncated:
                ended_by = "time_limit"
                break
        wall = time.monotonic() - started
        goals_met, goals = self.sim.goals_met() or (None, None)
        return EpisodeResult(
            task=self.sim.task,
            episode=episode,
            seed=self.seed,
            success=success,
            steps=steps,
            timeouts=timeouts,
            stale_actions=stale,
            mode=config.mode,
            wall_s=round(wall, 4),
            steps_per_s=round(steps / wall, 3) if wall > 0 else 0.0,
            ended_by=ended_by,
            late_ticks=late_ticks,
            goals_met=goals_met,
            goals=goals,
            **ages.summary(),
        )

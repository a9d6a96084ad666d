"""What crt-vla acts on when it acts on restored frames, and what it does when crt-node goes quiet.

Every step's corrupted frame reaches crt-vla as well as crt-node, so the frames themselves say when
a restored one is missing: the restored frame of an (episode, step) is due within
``deadline_periods`` frame periods (``DEADLINE_PERIODS``, two, at most) of the arrival here of that
step's corrupted frame. When it is not, the restorer is lost, and ``--on-restorer-loss`` decides:

- ``fallback``: act on that step's corrupted frame, then on every corrupted frame as it arrives
  (waiting again each step would make every action two periods late);
- ``hold``: act on nothing for that step; its restored frame, should it still come, is used, and
  a later step's supersedes it;
- ``stop``: act on nothing more; the node stops and says why.

The first restored frame that arrives while the restorer is lost, of any step, ends the loss
(``restorer-back``); from the next step on, restored frames are waited for again. Every loss and
return is an :class:`Event` (the node logs, records and counts it).

The frame period is ``frame_period_s`` when given, else measured from the corrupted frames: the
median of the last ``PERIOD_WINDOW`` step-to-step intervals of the camera's send stamps (the
frame's first hop; the arrival time for a frame without hops), taken only while the restorer
delivers (the wait after a loss, or a lockstep bridge's action timeout, is not the camera's period);
until ``PERIOD_MIN_SAMPLES`` intervals are measured it is ``UNMEASURED_PERIOD_S`` (the first few
arrivals can come bunched, and a period taken from two of them would make the deadline tiny).
Send stamps, not arrivals: a jittery link delivers frames in bunches, and a period measured from
their arrivals collapsed to 3.5 ms at 30 Hz under 50 ms of jitter (bench/wire_faults.py), making
every restored frame "missing". In lockstep the measured period is the loop's step time (the
camera sends the next step when the action came), which contains the restore itself, so a healthy
restorer is inside the deadline.

Pure: no bus and no clock of its own. Times are the bus's Unix nanoseconds (those of the frames'
``recv_unix_ns``, stamped on arrival), passed in, so every decision can be tested with made-up times.
"""

from __future__ import annotations

import statistics
from collections import OrderedDict, deque
from dataclasses import dataclass, field

from crt_bridge.bus import Received, keys
from crt_bridge.bus.wire import Frame

FALLBACK, HOLD, STOP = "fallback", "hold", "stop"
POLICIES = (FALLBACK, HOLD, STOP)
LOST, BACK, STOPPED = "restorer-lost", "restorer-back", "stopped"

# The bound: a missing restored frame is noticed at most two frame periods after its step's
# corrupted frame arrived. A shorter deadline notices a dead restorer sooner and takes a slow one
# for dead more often.
DEADLINE_PERIODS = 2.0
PERIOD_WINDOW = 16
PERIOD_MIN_SAMPLES = 5
UNMEASURED_PERIOD_S = 0.5
# Steps waiting for their restored frame at once: a few periods of a restorer slower than the camera.
# Bounded, so a dead restorer under ``hold`` cannot make the node hold frames without end.
WAITING_WINDOW = 8


@dataclass(frozen=True)
class Event:
    what: str  # LOST, BACK or STOPPED
    episode: int
    step: int
    unix_ns: int
    detail: str
    # How long after the step's corrupted frame arrived (None: not known, e.g. its frame was superseded).
    waited_ms: float | None = None


@dataclass(frozen=True)
class Pick:
    """A frame to act on, and the key it came on."""

    received: Received[Frame]
    key: str


@dataclass
class FailoverCounts:
    """For the node's whole life (the node's health reports them; crt-eval takes per-episode
    differences)."""

    restored_frames: int = 0
    fallback_frames: int = 0
    restorer_losses: int = 0
    restorer_returns: int = 0
    # Steps given up without an action: held and never restored, or superseded by a later step.
    unanswered_steps: int = 0

    def settings(self) -> dict[str, str]:
        return {name: str(value) for name, value in vars(self).items()}


@dataclass
class _Waiting:
    received: Received[Frame]
    deadline_ns: int
    overdue: bool = False  # its deadline passed (or it came while the restorer was lost)


@dataclass
class Failover:
    """The decision, fed the frames of both keys as they arrive and the time as it passes."""

    policy: str = FALLBACK
    frame_period_s: float | None = None
    deadline_periods: float = DEADLINE_PERIODS
    counts: FailoverCounts = field(default_factory=FailoverCounts)
    lost: bool = False
    stopped: Event | None = None

    def __post_init__(self):
        if self.policy not in POLICIES:
            raise ValueError(f"unknown restorer-loss policy {self.policy!r}: expected one of {POLICIES}")
        if self.frame_period_s is not None and not 0 < self.frame_period_s <= 60:
            raise ValueError(f"the frame period must be in (0, 60] s, not {self.frame_period_s}")
        if not 0 < self.deadline_periods <= DEADLINE_PERIODS:
            raise ValueError(f"the deadline must be in (0, {DEADLINE_PERIODS:g}] frame periods, not "
                             f"{self.deadline_periods}")
        self._waiting: OrderedDict[tuple[int, int], _Waiting] = OrderedDict()
        self._current: tuple[int, int] | None = None  # the (episode, step) acted on last
        self._current_sent_ns: int | None = None  # when the camera sent that frame (its first hop)
        self._intervals: deque[float] = deque(maxlen=PERIOD_WINDOW)
        self._last_arrival: tuple[int, int, int] | None = None

    @property
    def period_s(self) -> float:
        if self.frame_period_s is not None:
            return self.frame_period_s
        if len(self._intervals) < PERIOD_MIN_SAMPLES:
            return UNMEASURED_PERIOD_S
        return statistics.median(self._intervals)

    @property
    def deadline_s(self) -> float:
        return self.deadline_periods * self.period_s

    def corrupted(self, received: Received[Frame]) -> list[Pick | Event]:
        """A corrupted frame arrived: its step now waits for its restored frame (or, while the
        restorer is lost under ``fallback``, is acted on at once)."""
        frame = received.message
        step = (frame.episode, frame.step)
        if self.stopped or not self._is_new(frame) or step in self._waiting:
            return []
        self._forget_other_episodes(frame.episode)
        self._measure(frame.episode, frame.step, _camera_sent_ns(frame) or received.recv_unix_ns)
        if self.lost and self.policy == FALLBACK:
            # The steps still waiting for the restorer are answered first, oldest first: left
            # waiting, this newer frame would supersede them and they would go unanswered.
            out = [self._act(waiting.received, keys.CAM_CORRUPTED) for waiting in list(self._waiting.values())]
            return out + [self._act(received, keys.CAM_CORRUPTED)]
        deadline = received.recv_unix_ns + round(self.deadline_s * 1e9)
        self._waiting[step] = _Waiting(received, deadline, overdue=self.lost)
        if len(self._waiting) > WAITING_WINDOW:
            self._waiting.popitem(last=False)
            self.counts.unanswered_steps += 1
        return []

    def restored(self, received: Received[Frame]) -> list[Pick | Event]:
        """A restored frame arrived: the restorer is there; act on it unless its step is done."""
        if self.stopped:
            return []
        frame = received.message
        out: list[Pick | Event] = []
        if self.lost:
            self.lost = False
            self.counts.restorer_returns += 1
            waiting = self._waiting.get((frame.episode, frame.step))
            waited_ms = None if waiting is None else (received.recv_unix_ns - waiting.received.recv_unix_ns) / 1e6
            after = "" if waited_ms is None else f", {waited_ms:.0f} ms after its corrupted frame"
            out.append(Event(BACK, frame.episode, frame.step, received.recv_unix_ns,
                             f"a restored frame arrived again{after}", waited_ms))
        if self._is_new(frame):
            out.append(self._act(received, keys.CAM_RESTORED))
        return out

    def expire(self, now_ns: int) -> list[Pick | Event]:
        """The steps whose restored frame is overdue at ``now_ns``: the loss (at the first), then
        what the policy does about each. Steps still within their deadline go on waiting: a
        restorer that is only slow may yet deliver them."""
        due = [step for step, waiting in self._waiting.items() if not waiting.overdue and waiting.deadline_ns <= now_ns]
        if not due:
            return []
        out: list[Pick | Event] = []
        if not self.lost:
            self.lost = True
            self.counts.restorer_losses += 1
            waited_ms = (now_ns - self._waiting[due[0]].received.recv_unix_ns) / 1e6
            out.append(Event(LOST, *due[0], now_ns,
                             f"no restored frame {waited_ms:.0f} ms after the corrupted one (deadline "
                             f"{1e3 * self.deadline_s:.0f} ms: {self.deadline_periods:g} frame periods of "
                             f"{1e3 * self.period_s:.1f} ms); on-restorer-loss {self.policy}", waited_ms))
        if self.policy == STOP:
            self.stopped = Event(STOPPED, *due[0], now_ns, f"restorer lost at episode {due[0][0]} step "
                                 f"{due[0][1]} and --on-restorer-loss stop: acting on nothing more")
            self._waiting.clear()
            return out + [self.stopped]
        for step in due:
            waiting = self._waiting[step]
            if self.policy == FALLBACK:
                del self._waiting[step]
                out.append(self._act(waiting.received, keys.CAM_CORRUPTED))
            else:
                waiting.overdue = True
        return out

    def next_deadline_ns(self) -> int | None:
        """When :meth:`expire` next has something to do (None: nothing waits on a deadline)."""
        due = [waiting.deadline_ns for waiting in self._waiting.values() if not waiting.overdue]
        return min(due) if due else None

    def state(self) -> str:
        return "stopped" if self.stopped else "lost" if self.lost else "ok"

    def _is_new(self, frame: Frame) -> bool:
        # In the same episode, only a later step is new. Episode ids are not in order (the warm-up's
        # is the largest, an evaluation runs an id again under another condition), so another
        # episode's frame is new unless the camera sent it before the frame acted on last: a bridge
        # runs one episode at a time, but a jittery link can deliver a late restored frame of the
        # episode before after the next episode's first corrupted one (bench/wire_faults.py).
        current = self._current
        if current is None:
            return True
        if frame.episode == current[0]:
            return frame.step > current[1]
        sent = _camera_sent_ns(frame)
        return sent is None or self._current_sent_ns is None or sent > self._current_sent_ns

    def _act(self, received: Received[Frame], key: str) -> Pick:
        frame = received.message
        for step in [s for s in self._waiting if s[0] == frame.episode and s[1] <= frame.step]:
            del self._waiting[step]
            if step[1] < frame.step:  # superseded: acting on it now would be a stale action
                self.counts.unanswered_steps += 1
        self._current = (frame.episode, frame.step)
        self._current_sent_ns = _camera_sent_ns(frame)
        if key == keys.CAM_RESTORED:
            self.counts.restored_frames += 1
        else:
            self.counts.fallback_frames += 1
        return Pick(received, key)

    def _forget_other_episodes(self, episode: int) -> None:
        for step in [s for s in self._waiting if s[0] != episode]:
            del self._waiting[step]
            self.counts.unanswered_steps += 1

    def _measure(self, episode: int, step: int, sent_ns: int) -> None:
        last, self._last_arrival = self._last_arrival, (None if self.lost else (episode, step, sent_ns))
        if self.lost or last is None or last[0] != episode or step <= last[1]:
            return
        self._intervals.append((sent_ns - last[2]) / 1e9 / (step - last[1]))


def _camera_sent_ns(frame: Frame) -> int | None:
    """When the frame's first hop (the camera) sent it; None for a frame without hops."""
    return frame.hops[0].send_unix_ns if frame.hops else None

"""``crt-expert``: the scripted experts as a bus node, Meta-World's and LIBERO-10's.

Subscribes frames (``robot/cam/raw`` by default) and answers each with the scripted expert's
action for the frame's task, on ``robot/action``, for the frame's episode and step. The experts
read the privileged state, not pixels:

- Meta-World (``metaworld.policies``): the bridge puts the full 39-float observation in
  ``Frame.state``.
- LIBERO-10 (:mod:`crt_bridge.sim.libero_expert`): ``crt-sim --privileged-state`` puts the task's
  privileged scene in ``Frame.state`` after the 9 proprio floats
  (:mod:`crt_bridge.sim.libero_scene`); one expert per episode, made again when the frame's
  episode changes or its step is 0 (LIBERO's experts have state: the skill they are in).

    crt-expert                      # until interrupted
    crt-expert --count 200          # answer 200 frames, then exit
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from crt_bridge.bus import HopPublisher, LatestSubscriber, action_for, add_bus_arguments, keys, open_session_from_args
from crt_bridge.logs import setup_logging
from crt_bridge.sim import is_libero

log = logging.getLogger(__name__)

NODE = "scripted-expert"  # Meta-World and LIBERO experts answer under one name
STATE_LEN = 39


class MetaWorldExpert:
    """``action(task, state)`` for ``metaworld/<env-name>`` tasks; one policy object per task."""

    def __init__(self):
        from crt_bridge.sim.gl import configure_gl

        configure_gl()  # before metaworld imports mujoco
        from metaworld.policies import ENV_POLICY_MAP

        self._classes = ENV_POLICY_MAP
        self._policies: dict = {}

    def action(self, task: str, state) -> np.ndarray:
        benchmark, _, name = task.partition("/")
        if benchmark != "metaworld" or name not in self._classes:
            raise ValueError(f"no scripted expert for task {task!r} (Meta-World MT50 tasks only)")
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (STATE_LEN,):
            raise ValueError(f"the expert needs the {STATE_LEN}-float Meta-World observation, got {state.shape}")
        if name not in self._policies:
            self._policies[name] = self._classes[name]()
        return np.asarray(self._policies[name].get_action(state), dtype=np.float32)


class LiberoExperts:
    """``action(task, state, episode, step)`` for ``libero_10/<i>`` tasks: the scripted expert of
    the frame's episode (a new one at each new episode, or at step 0)."""

    def __init__(self):
        self._episode: tuple[str, int] | None = None
        self._expert = None

    def action(self, task: str, state, episode: int, step: int) -> np.ndarray:
        from crt_bridge.sim.libero_expert import Expert
        from crt_bridge.sim.libero_scene import layout_for

        benchmark, _, index = task.partition("/")
        if benchmark != "libero_10" or not index.isdigit() or not 0 <= int(index) < 10:
            raise ValueError(f"no scripted expert for task {task!r} (LIBERO-10 tasks libero_10/0..9 only)")
        if self._expert is None or self._episode != (task, episode) or step == 0:
            self._expert = Expert(layout_for(task))
            self._episode = (task, episode)
        return self._expert.act(state)

    def waiting(self, task: str, state, episode: int, step: int) -> np.ndarray:
        """The action of the frame's expert while it waits (:meth:`Expert.waiting`): its skill does
        not advance. Only for an episode :meth:`action` has begun."""
        if self._expert is None or self._episode != (task, episode):
            raise ValueError(f"no expert has begun episode {episode} of {task!r}: nothing to wait on")
        return self._expert.waiting(state)


class Experts:
    """Dispatches a frame to its benchmark's expert; each is made on its first frame."""

    def __init__(self):
        self._metaworld: MetaWorldExpert | None = None
        self._libero: LiberoExperts | None = None

    def action(self, frame) -> np.ndarray:
        if is_libero(frame.task):
            self._libero = self._libero or LiberoExperts()
            return self._libero.action(frame.task, frame.state, frame.episode, frame.step)
        self._metaworld = self._metaworld or MetaWorldExpert()
        return self._metaworld.action(frame.task, frame.state)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-expert", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames-key", default=keys.CAM_RAW, help="where frames come from")
    parser.add_argument("--action-key", default=keys.ACTION)
    parser.add_argument("--count", type=int, help="answer this many frames, then exit")
    parser.add_argument("--idle-timeout-s", type=float, help="exit 0 after this long without a frame")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(log.name)

    experts = Experts()
    session = open_session_from_args(args)
    try:
        frames = LatestSubscriber.frames(session, args.frames_key)
        actions = HopPublisher(session, args.action_key, NODE)
        print(f"crt-expert: answering {args.frames_key} on {args.action_key}", file=sys.stderr, flush=True)
        answered = 0
        while args.count is None or answered < args.count:
            received = frames.recv(timeout=args.idle_timeout_s)
            if received is None:
                log.info("no frame for %.1f s; exiting after %d actions", args.idle_timeout_s, answered)
                break
            frame = received.message
            try:
                vector = experts.action(frame)
            except ValueError as err:
                log.warning("episode %d step %d: %s", frame.episode, frame.step, err)
                continue
            # The action carries the frame's hops, so the whole loop can be timed hop by hop.
            actions.publish(action_for(frame, vector.tolist()), received.recv_unix_ns)
            answered += 1
        log.info("answered %d frames; %s", answered, frames.stats)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``crt-expert``: the Meta-World scripted expert as a bus node.

Subscribes frames (``robot/cam/raw`` by default) and answers each with the action of
``metaworld.policies`` for the frame's task, on ``robot/action``, for the frame's episode and step.
The scripted policies read the privileged observation, not pixels: the bridge puts the full
39-float Meta-World observation in ``Frame.state``, and that is what drives them here.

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

log = logging.getLogger(__name__)

NODE = "metaworld-expert"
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-expert", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames-key", default=keys.CAM_RAW, help="where frames come from")
    parser.add_argument("--action-key", default=keys.ACTION)
    parser.add_argument("--count", type=int, help="answer this many frames, then exit")
    parser.add_argument("--idle-timeout-s", type=float, help="exit 0 after this long without a frame")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(log.name)

    expert = MetaWorldExpert()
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
                vector = expert.action(frame.task, frame.state)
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

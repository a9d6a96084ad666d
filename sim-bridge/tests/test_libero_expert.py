"""LIBERO-10 scripted experts: one covered task succeeds in process (physics only) and across the
bus (crt-sim --privileged-state -> crt-expert), and the expert is a function of the states it saw."""

from __future__ import annotations

import json

import numpy as np

# "pick up the book and place it in the back compartment of the caddy": the shortest covered task
# (~150 steps), so the bus test stays well inside a minute.
TASK, INIT_STATE = "5", 0


def test_the_expert_puts_the_book_in_the_caddy_in_process(gl):
    from crt_bridge.sim.libero import LiberoSim
    from crt_bridge.sim.libero_expert import MAX_STEPS, Expert
    from crt_bridge.sim.libero_scene import layout_for

    sim = LiberoSim(TASK, seed=0, cameras=[], privileged_state=True)
    layout = layout_for(f"libero_10/{TASK}")
    try:
        expert = Expert(layout)
        obs = sim.reset(INIT_STATE)
        assert sim.goals_met() == (0, 1)
        states, actions = [], []
        while len(actions) < MAX_STEPS and not obs.success:
            states.append(obs.state)
            actions.append(expert.act(obs.state))
            obs = sim.step(actions[-1])
        goals = sim.goals_met()
    finally:
        sim.close()
    assert obs.success, f"no success in {len(actions)} steps; the expert ended in {expert.phase!r}"
    assert goals == (1, 1)  # the book in the caddy's back compartment: the one goal
    assert all(a.shape == (7,) and np.all(np.abs(a) <= 1) for a in actions)
    # Deterministic: a fresh expert shown the same states acts the same.
    replay = Expert(layout)
    assert all(np.array_equal(replay.act(state), action) for state, action in zip(states, actions, strict=True))


def test_an_expert_episode_succeeds_across_the_bus(gl, port, spawn, tmp_path, console_script):
    expert = spawn(console_script("crt-expert"), "--zenoh-port", str(port), "--idle-timeout-s", "60")
    results = tmp_path / "results.jsonl"
    sim = spawn(
        console_script("crt-sim"),
        *("--task", f"libero_10/{TASK}", "--episodes", "1", "--seed", "0", "--privileged-state"),
        # One small camera, the cheap render: a frame must carry an image; the expert reads none.
        *("--camera", "wrist", "--width", "32", "--height", "32", "--render-quality", "fast"),
        *("--action-timeout-s", "20", "--zenoh-port", str(port), "--results", str(results)),
    )
    _, err = sim.communicate(timeout=240)
    assert sim.returncode == 0, err
    (line,) = [json.loads(text) for text in results.read_text().splitlines()]
    assert line["task"] == f"libero_10/{TASK}" and line["episode"] == INIT_STATE
    assert line["success"] is True and line["ended_by"] == "success", line
    assert (line["goals_met"], line["goals"]) == (1, 1)
    assert line["timeouts"] == 0 and line["stale_actions"] == 0
    expert.kill()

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


def _hand_off_the_release_point_when_lowering(monkeypatch, line_up: float | None) -> float:
    """Task 7 from init state 0: how far (xy, m) the hand is from where it lets the alphabet soup go
    at the step the expert starts to lower the can into the basket."""
    from dataclasses import replace

    from crt_bridge.sim import libero_expert
    from crt_bridge.sim.libero import LiberoSim
    from crt_bridge.sim.libero_scene import layout_for

    key = "basket/contain_region"
    rule = replace(libero_expert.PLACES[key], line_up=line_up)
    monkeypatch.setitem(libero_expert.PLACES, key, rule)
    sim = LiberoSim("7", seed=0, cameras=[], privileged_state=True)
    try:
        expert = libero_expert.Expert(layout_for("libero_10/7"))
        obs = sim.reset(0)
        for _ in range(libero_expert.MAX_STEPS):
            obs = sim.step(expert.act(obs.state))
            if expert.phase.startswith("place alphabet_soup"):
                break
        else:
            raise AssertionError(f"the expert never lowered the can; it ended in {expert.phase!r}")
        # The first of the two objects sharing the basket: half a spread before the centre.
        shift = -0.5 * np.asarray(rule.spread)
        goal = libero_expert.place_point(expert, "alphabet_soup_1", "basket_1_contain_region", rule)[:2] + shift
        return float(np.linalg.norm(expert.scene.eef_pos[:2] - goal))
    finally:
        sim.close()


def test_a_drop_lowers_only_once_the_hand_is_lined_up_as_near_as_the_rule_asks(gl, monkeypatch):
    """``Place.line_up``: the default lets the hand start down 1.5 cm off (here it does, by more
    than 5 mm); a rule asking for 5 mm holds it until it is that near."""
    default = _hand_off_the_release_point_when_lowering(monkeypatch, None)
    tight = _hand_off_the_release_point_when_lowering(monkeypatch, 0.005)
    assert 0.005 < default <= 0.015 + 1e-3
    assert tight <= 0.005 + 1e-3

"""Protocols, held-out seeds and the statistics of the table: what makes a closed-loop number
trustworthy, checked without running a policy."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from crt_bridge.eval.protocol import ProtocolError, load
from crt_bridge.eval.report import markdown, summarize
from crt_bridge.eval.stats import mcnemar_exact, paired, wilson
from crt_bridge.sim.seeds import TEST_SEEDS, ReservedSeedRefused, refuse_test_seed

REPO = Path(__file__).resolve().parents[2]
PROTOCOLS = sorted((REPO / "eval" / "protocols").glob("*.toml"))
TEMPLATE = """
name = "{name}"
purpose = "{purpose}"
benchmark = "metaworld"
tasks = ["reach-v3", "push-v3"]
scene_seeds = {seeds}
episodes_per_task = {per_task}
max_steps = 10
size = 64
[policy]
path = "sim-bridge/checkpoints/metaworld-pixel"
sha256 = "x"
[crt]
model = "models/metaworld.onnx"
sha256 = "y"
"""


def write(tmp_path: Path, **fields) -> Path:
    values = {"name": "t", "purpose": "dev", "seeds": "[500]", "per_task": 5} | fields
    path = tmp_path / "p.toml"
    path.write_text(TEMPLATE.format(**values))
    return path


@pytest.mark.parametrize("path", PROTOCOLS, ids=[p.stem for p in PROTOCOLS])
def test_every_shipped_protocol_draws_distinct_scenes_from_its_own_seed_range(path):
    protocol = load(path)
    episodes = protocol.episodes()
    for task in protocol.tasks:
        scenes = [e.scene for e in episodes if e.task == task]
        assert len(scenes) == protocol.episodes_per_task == len(set(scenes)), task
    assert len({e.episode for e in episodes}) == len(episodes), "episode ids repeat"
    assert all(s in TEST_SEEDS for s in protocol.scene_seeds) == (protocol.purpose == "test")
    # The same file gives the same plan (the scenes are fixed before anything runs).
    assert load(path).episodes() == episodes


def test_a_protocol_can_run_another_protocols_scenes(tmp_path):
    """By default each protocol draws its own scenes (seeded by its name); ``scene_draw`` names
    another protocol whose draw to reuse, so two policies or CRTs pair by scene across runs."""
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir(), (tmp_path / "c").mkdir()
    first = load(write(tmp_path / "a", name="first"))
    other = load(write(tmp_path / "b", name="second"))
    assert [e.scene for e in other.episodes()] != [e.scene for e in first.episodes()]
    path = write(tmp_path / "c", name="second")
    path.write_text(path.read_text().replace('scene_seeds = [500]', 'scene_seeds = [500]\nscene_draw = "first"'))
    reused = load(path)
    assert reused.name == "second" and reused.episodes() == first.episodes()
    path.write_text(path.read_text().replace('scene_draw = "first"', "scene_draw = 3"))
    with pytest.raises(ProtocolError, match="scene_draw must be another protocol's name"):
        load(path)


def test_a_protocol_names_where_the_camera_stands(tmp_path):
    assert load(write(tmp_path)).camera_placement == "metaworld"  # the XML's pose, when the key is absent
    path = write(tmp_path)
    path.write_text(path.read_text().replace("size = 64", 'size = 64\ncamera_placement = "lerobot"'))
    assert load(path).camera_placement == "lerobot"
    path.write_text(path.read_text().replace('"lerobot"', '"nearer"'))
    with pytest.raises(ProtocolError, match="camera_placement must be one of metaworld, lerobot"):
        load(path)


def test_a_policy_is_run_only_with_the_camera_where_its_demonstrations_had_it():
    from crt_bridge.eval.protocol_run import EvalError, check_policy_view

    protocol = load(REPO / "eval" / "protocols" / "metaworld-mt10-dev.toml")  # its policy saw the XML's pose
    check_policy_view(protocol.policy_path, protocol.camera_placement)
    with pytest.raises(EvalError, match="learned from frames with the 'metaworld' camera placement"):
        check_policy_view(protocol.policy_path, "lerobot")


def test_a_training_snapshot_is_checked_against_its_runs_record(tmp_path):
    from crt_bridge.eval.protocol_run import EvalError, check_policy_view

    snapshot = tmp_path / "run" / "epochs" / "004"
    snapshot.mkdir(parents=True)
    (tmp_path / "run" / "training.json").write_text(json.dumps({"data": {"camera_placement": "lerobot"}}))
    check_policy_view(snapshot, "lerobot")
    with pytest.raises(EvalError, match="'lerobot' camera placement"):
        check_policy_view(snapshot, "metaworld")
    check_policy_view(tmp_path / "elsewhere", "metaworld")  # no record (a hub policy): nothing to check


def test_the_test_and_dev_protocols_share_no_scene():
    # Every protocol of each purpose, not the last one read: their scenes pooled per purpose.
    plans: dict[str, set] = {}
    for path in PROTOCOLS:
        protocol = load(path)
        plans.setdefault(protocol.purpose, set()).update((e.task, e.scene) for e in protocol.episodes())
    assert set(plans) == {"dev", "test"}
    assert not plans["dev"] & plans["test"]


def test_a_protocols_seeds_must_match_its_purpose(tmp_path):
    with pytest.raises(ProtocolError, match="test protocol's scene_seeds must lie in 1000-1999"):
        load(write(tmp_path, purpose="test", seeds="[500]"))
    with pytest.raises(ProtocolError, match="dev protocol's scene_seeds must lie in 500-999"):
        load(write(tmp_path, purpose="dev", seeds="[1000]"))
    with pytest.raises(ProtocolError, match="purpose must be one of"):
        load(write(tmp_path, purpose="final"))
    with pytest.raises(ProtocolError, match="episodes_per_task must be 1-50"):
        load(write(tmp_path, per_task=51))
    assert len(load(write(tmp_path, seeds="[500, 501]", per_task=80)).episodes()) == 160


def test_a_protocol_without_a_crt_is_the_policys_own_clean_condition(tmp_path):
    policy_only = TEMPLATE[:TEMPLATE.index("[crt]")]
    path = tmp_path / "policy.toml"
    path.write_text(policy_only.format(name="p", purpose="dev", seeds="[500]", per_task=5))
    protocol = load(path)
    assert [c.name for c in protocol.conditions()] == ["clean"] and protocol.model is None
    for extra in ('corruptions = ["water-drops"]', "gated = true", "unrestored = false"):
        path.write_text(policy_only.replace("[policy]", f"{extra}\n[policy]").format(
            name="p", purpose="dev", seeds="[500]", per_task=5))
        with pytest.raises(ProtocolError, match="need a \\[crt\\] table"):
            load(path)
    # With a CRT, the paper's twelve.
    assert len(load(write(tmp_path)).conditions()) == 12


def test_a_second_crt_can_leave_out_the_cells_another_run_has(tmp_path):
    # unrestored = false: clean, clean + CRT and each corruption + CRT; the unrestored corrupted
    # cells are the first CRT's run's, on the same scenes.
    path = tmp_path / "second.toml"
    path.write_text(TEMPLATE.replace("[policy]", "unrestored = false\n[policy]").format(
        name="t", purpose="dev", seeds="[500]", per_task=5))
    conditions = load(path).conditions()
    assert [c.name for c in conditions if not c.restored] == ["clean"]
    assert len(conditions) == 7 and sum(c.restored for c in conditions) == 6
    assert [c.name for c in conditions] == [c.name for c in load(write(tmp_path)).conditions()
                                            if c.restored or c.name == "clean"]
    path.write_text(TEMPLATE.replace("[policy]", 'unrestored = "no"\n[policy]').format(
        name="t", purpose="dev", seeds="[500]", per_task=5))
    with pytest.raises(ProtocolError, match="unrestored must be true or false"):
        load(path)


def test_scenes_are_distinct_in_the_simulator_too(gl, tmp_path):
    """Distinct (seed, variation) ids are distinct placements: checked on Meta-World itself."""
    from crt_bridge.eval.protocol_run import scene_hash
    from crt_bridge.sim.metaworld import MetaWorldSim

    protocol = load(write(tmp_path, per_task=12))
    sim = MetaWorldSim("reach-v3", seed=500, width=32, height=32)
    try:
        hashes = [scene_hash(sim.reset(e.episode, (e.scene.seed, e.scene.variation)).info)
                  for e in protocol.episodes() if e.task == "metaworld/reach-v3"]
        assert len(set(hashes)) == 12
        again = sim.reset(0, (500, 7)).info
        assert scene_hash(again) == scene_hash(sim.reset(3, (500, 7)).info), "a scene is its (seed, variation)"
    finally:
        sim.close()


def test_data_collectors_refuse_test_seeds(tmp_path, console_script):
    import subprocess

    with pytest.raises(ReservedSeedRefused, match="reserved for the test protocols"):
        refuse_test_seed(1000, "me")
    refuse_test_seed(999, "me")  # a dev seed is fine for a collector
    from crt_bridge.data.recorders import record_libero, record_metaworld

    for record in (record_metaworld, record_libero):
        with pytest.raises(ReservedSeedRefused):
            record(tmp_path / record.__name__, ["x"], episodes=1, seed=1234, width=8, height=8, cameras=None,
                   **({"steps": 1} if record is record_libero else {}))
    run = subprocess.run([console_script("crt-vla-collect"), str(tmp_path / "c"), "--task", "reach-v3",
                          "--seed", "1500"], capture_output=True, text=True)
    assert run.returncode == 2 and "reserved for the test protocols" in run.stderr
    run = subprocess.run([console_script("crt-dataset"), "metaworld", str(tmp_path / "d"), "--task", "reach-v3",
                          "--seed", "1001"], capture_output=True, text=True)
    assert run.returncode == 2 and "reserved for the test protocols" in run.stderr


def test_wilson_and_exact_mcnemar_against_known_values():
    low, high = wilson(4, 12)
    assert (round(low, 4), round(high, 4)) == (0.1381, 0.6094)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)
    # 4/12 -> 7/12 with 3 gained and 0 lost is p = 0.25; the pooled 33/60 -> 37/60 example
    # is 12 gained, 8 lost.
    assert mcnemar_exact(3, 0) == pytest.approx(0.25)
    assert mcnemar_exact(12, 8) == pytest.approx(0.5034, abs=1e-4)
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 1024)
    both = paired({("t", 0): True, ("t", 1): False, ("t", 2): False}, {("t", 0): False, ("t", 1): True, ("t", 3): True})
    assert (both.n, both.gained, both.lost) == (2, 1, 1)


def test_the_summary_pairs_by_scene_and_the_table_says_what_the_json_says():
    records = []
    for episode in range(20):
        records.append({"condition": "clean", "task": "t", "episode": episode, "success": episode < 18})
        records.append({"condition": "noise", "task": "t", "episode": episode, "success": episode < 4})
        records.append({"condition": "noise+crt", "task": "t", "episode": episode, "success": episode < 16})
    summary = summarize(["clean", "noise", "noise+crt"], records)
    crt = summary[2]
    assert (crt["k"], crt["n"]) == (16, 20)
    assert (crt["vs"]["gained"], crt["vs"]["lost"], crt["vs"]["significant"]) == (12, 0, True)
    assert crt["ratio_to_clean"] == pytest.approx(16 / 18)
    results = {"protocol": {"name": "p", "purpose": "dev", "tasks": ["t"], "episodes_per_task": 20,
                            "scene_seeds": [500], "max_steps": 10, "size": 64},
               "protocol_sha256": "ab" * 32, "git_revision": "abc", "summary": summary, "timeouts": 0, "episodes": 60}
    table = markdown(json.loads(json.dumps(results)))
    assert "| noise+crt | 16/20 | 80.0 | 58.4-91.9 | 0.89 | +12 / -0 (of 20) | 0.000488 **significant** |" in table
    # Every task on its own too.
    assert crt["per_task"] == {"t": [16, 20]}
    assert "| t | 18/20 | 4/20 | 16/20 |" in table


def test_goal_predicates_met_are_tallied_per_task_where_the_simulator_has_them():
    """LIBERO's episodes record how many goal predicates held at the end: the summary sums them per
    task, and the table says how far the failures got; Meta-World's records have none and no such
    table."""
    records = [{"condition": "clean", "task": "libero_10/7", "episode": e, "success": e == 0,
                "goals_met": [2, 1, 1, 0][e], "goals": 2} for e in range(4)]
    records.append({"condition": "clean", "task": "libero_10/5", "episode": 4, "success": False, "goals_met": 0,
                    "goals": 1})
    (row,) = summarize(["clean"], records)
    assert row["goals_per_task"] == {"libero_10/5": [0, 1], "libero_10/7": [4, 8]}
    results = {"protocol": {"name": "p", "purpose": "dev", "tasks": ["libero_10/5", "libero_10/7"],
                            "episodes_per_task": 4, "scene_seeds": [500], "max_steps": 520, "size": 128},
               "protocol_sha256": "ab" * 32, "git_revision": "abc", "summary": [row], "timeouts": 0, "episodes": 5}
    table = markdown(results)
    assert "Goal predicates met at the episodes' ends" in table and "| libero_10/7 | 4/8 |" in table
    plain = summarize(["clean"], [{"condition": "clean", "task": "t", "episode": 0, "success": True}])
    assert "goals_per_task" not in plain[0]
    assert "Goal predicates" not in markdown(results | {"summary": plain})


def test_a_crt_row_whose_unrestored_cell_is_another_runs_carries_no_test():
    # unrestored = false: "noise" is not this run's condition, so noise+crt has nothing to pair with.
    records = [{"condition": c, "task": "t", "episode": e, "success": e < 3} for c in ("clean", "noise+crt")
               for e in range(5)]
    summary = summarize(["clean", "noise+crt"], records)
    assert "vs" not in summary[1] and (summary[1]["k"], summary[1]["n"]) == (3, 5)
    # A run still under way (noise planned, none run yet) keeps the row's test, over 0 pairs.
    assert summarize(["clean", "noise", "noise+crt"], records)[2]["vs"]["n"] == 0


def test_committed_protocol_tables_are_what_their_json_makes():
    """A protocol run's table.md is rendered from its results.json: nothing edited by hand."""
    folders = [p.parent for p in (REPO / "results").glob("*/results.json")
               if "protocol_sha256" in json.loads(p.read_text())]
    for folder in folders:
        results = json.loads((folder / "results.json").read_text())
        assert (folder / "table.md").read_text() == markdown(results), folder


def test_the_proxy_study_ranks_cells_and_pairs_them_by_scene():
    from crt_bridge.eval.proxy import CLEAN_ROW, cells, spearman, study

    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(0.9486833)
    fidelity = {
        CLEAN_ROW: {"identity": {"action_fidelity": 0.0}, "crt": {"action_fidelity": 0.1}},
        "gaussian-noise:0.2": {"identity": {"action_fidelity": 0.2}, "crt": {"action_fidelity": 0.3}},
        "centered-square:0.3": {"identity": {"action_fidelity": 0.7}, "crt": {"action_fidelity": 0.8}},
    }
    # Success falls as fidelity rises: scene s succeeds in a cell with rate r when s / 10 < r.
    rates = {"clean": 0.9, "clean+crt": 0.8, "gaussian-noise:0.2": 0.7, "gaussian-noise:0.2+crt": 0.5,
             "centered-square": 0.3, "centered-square+crt": 0.2, "centered-square+crt@detect": 0.9}
    episodes = [{"condition": c, "task": "t", "episode": s, "success": s / 10 < r}
                for c, r in rates.items() for s in range(10)]
    result = study(fidelity, episodes, resamples=200)
    assert result["cells"] == 6 and result["scenes"] == 10, "the gated row has no fidelity: left out"
    assert result["rho"] == pytest.approx(-1.0)
    assert result["ci95"][1] <= -0.8
    renamed = {label: {("near" if m == "crt" else m): v for m, v in methods.items()}
               for label, methods in fidelity.items()}
    assert len(cells(renamed, episodes)) == 3, "a CRT scored under another name is left out unless named"
    assert study(renamed, episodes, resamples=200, crt="near") == result


def test_the_plot_draws_a_cell_at_100_percent(tmp_path):
    """At k = n the Wilson bound is 1 - 1e-16: the error bar must not come out negative."""
    from crt_bridge.eval.report import bar_plot

    summary = summarize(["clean", "clean+crt"], [{"condition": c, "task": "t", "episode": e, "success": True}
                                                 for c in ("clean", "clean+crt") for e in range(30)])
    bar_plot({"protocol": {"name": "p"}, "summary": summary}, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0


def test_restorer_losses_are_read_from_crt_vla_and_summed_over_episodes():
    from crt_bridge.eval.graph import EvalError
    from crt_bridge.eval.restorer import CRT_FIELDS, counts_of, crt_node_by_condition, totals

    settings = {"restorer_losses": "2", "restorer_returns": "1", "fallback_frames": "17", "episodes": "4"}
    assert counts_of(settings) == {"restorer_losses": 2, "restorer_returns": 1, "unrestored_steps": 17}
    assert counts_of({}) == {"restorer_losses": 0, "restorer_returns": 0, "unrestored_steps": 0}
    with pytest.raises(EvalError, match="not a count"):
        counts_of({"restorer_losses": "-1"})
    # A record written before the counts existed (a resumed log) adds nothing.
    records = [{"restorer_losses": 1, "restorer_returns": 1, "unrestored_steps": 5}, {"success": True}]
    assert totals(records) == {"restorer_losses": 1, "restorer_returns": 1, "unrestored_steps": 5}
    # crt-node's counts are summed only where every record has them: a missing reading is not a 0.
    crt = {"crt_frames_out": 30, "gate_passed_through": 28, "restore_failed": 1}
    assert totals([crt, crt]) == {"restorer_losses": 0, "restorer_returns": 0, "unrestored_steps": 0,
                                  "crt_frames_out": 60, "gate_passed_through": 56, "restore_failed": 2}
    assert "crt_frames_out" not in totals([crt, {}])
    with pytest.raises(EvalError, match="crt-node reports images_failed"):
        counts_of({"images_failed": "x"}, CRT_FIELDS, "crt-node")
    by_condition = crt_node_by_condition(["a", "b", "c"], [{"condition": "a", **crt}, {"condition": "a", **crt},
                                                           {"condition": "b", **crt}, {"condition": "b"}])
    assert by_condition == {"a": {"crt_frames_out": 60, "gate_passed_through": 56, "restore_failed": 2}}


def test_the_paper_table_sits_beside_ours_with_the_papers_own_ratios():
    from crt_bridge.eval.paper import TABLE_I, beside

    results = json.loads((REPO / "results" / "metaworld-pixel-dev" / "results.json").read_text())
    table = beside(results, "SmolVLA Meta-World")
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines() if line.startswith("| ")}
    # The paper's own numbers and Δ (Table I: Meta-World lines 0.5, 20.6 % = -64.48 % against clean 58).
    assert "20.6 % (×0.36)" in rows["horizontal-lines:0.5"] and "32.2 % (×0.56)" in rows["horizontal-lines:0.5"]
    assert TABLE_I["pi0.5 LIBERO-10"]["horizontal-lines:0.5"] == (2.0, 87.0)
    # Ours, from the JSON: the dev run's lines 0.5 went 2/30 -> 18/30, significantly.
    assert "(2/30;" in rows["horizontal-lines:0.5"] and "(18/30;" in rows["horizontal-lines:0.5"]
    assert " *" in rows["horizontal-lines:0.5"] and " *" not in rows["gaussian-noise:0.2"]
    # LIBERO's two rows side by side: pi0.5 lines 0.5 2 -> 87 of clean 90; SmolVLA 0 -> 3 of 43.
    both = beside(results, "pi0.5 LIBERO-10", "SmolVLA LIBERO-10")
    assert "pi0.5 LIBERO-10: +CRT | SmolVLA LIBERO-10: unrestored" in both.splitlines()[0]
    line = next(row for row in both.splitlines() if row.startswith("| horizontal-lines:0.5 "))
    assert line.endswith("| 2.0 % (×0.02) | 87.0 % (×0.97) | 0.0 % (×0.00) | 3.0 % (×0.07) |")


LIBERO_TEMPLATE = """
name = "l"
purpose = "{purpose}"
benchmark = "libero"
tasks = {tasks}
scene_seeds = {seeds}
episodes_per_task = {per_task}
max_steps = 10
size = 64
{extra}
[policy]
path = "p"
sha256 = "x"
"""


def write_libero(tmp_path: Path, **fields) -> Path:
    values = {"purpose": "dev", "tasks": '["libero_10/0", "libero_10/3"]', "seeds": "[500]", "per_task": 5,
              "extra": ""} | fields
    path = tmp_path / "libero.toml"
    path.write_text(LIBERO_TEMPLATE.format(**values))
    return path


def test_a_libero_protocol_draws_its_purposes_init_states(tmp_path):
    """LIBERO's scenes are (seed, init state): a dev protocol draws init states 30-34 only, a test
    one 35-49 only, so never one of the demonstrations' 0-29."""
    from crt_bridge.sim.seeds import DEV_INIT_STATES, TEST_INIT_STATES

    dev = load(write_libero(tmp_path))
    assert dev.tasks == ["libero_10/0", "libero_10/3"]
    assert dev.cameras == ["agentview", "wrist"] and dev.camera_placement is None and dev.render_quality is None
    for task in dev.tasks:
        states = sorted(e.scene.variation for e in dev.episodes() if e.task == task)
        assert states == list(DEV_INIT_STATES)
    test = load(write_libero(tmp_path, purpose="test", seeds="[1000, 1001]", per_task=30))
    scenes = [e.scene for e in test.episodes() if e.task == "libero_10/0"]
    assert len(set(scenes)) == 30 and {s.variation for s in scenes} == set(TEST_INIT_STATES)
    with pytest.raises(ProtocolError, match="episodes_per_task must be 1-5 \\(5 distinct init states per seed\\)"):
        load(write_libero(tmp_path, per_task=6))


def test_ad_hoc_libero_episodes_start_from_their_seeds_init_states():
    """crt-eval without a protocol: ``--seed 500`` runs LIBERO's dev init states, not the
    demonstrations' (once it ran init state ``episode % 50``: 0-4, training starts, at any seed)."""
    from crt_bridge.eval.run import ConditionRunner, Episodes
    from crt_bridge.eval.table import Condition
    from crt_bridge.sim.bridge import BridgeConfig
    from crt_bridge.sim.seeds import DEV_INIT_STATES, TEST_INIT_STATES, TRAINING_INIT_STATES, purpose_of

    def plan(seed):
        return Episodes(tasks=["libero_10/2", "reach-v3"], per_task=5, seed=seed, size=64, cameras=None,
                        bridge=BridgeConfig())

    assert [plan(500).scene("libero_10/2", e) for e in range(5)] == [(500, s) for s in DEV_INIT_STATES]
    assert {plan(1000).scene("libero_10/2", e)[1] for e in range(15)} == set(TEST_INIT_STATES)
    assert {plan(3).scene("libero_10/2", e)[1] for e in range(30)} == set(TRAINING_INIT_STATES)
    assert plan(500).scene("reach-v3", 0) is None, "a Meta-World scene is its (seed, episode)"
    # The runner hands each episode its scene: the episode ids run on across tasks, the scenes per task.
    asked = []

    class Bridge:
        def __init__(self, task):
            self.task = task

        def run_episode(self, episode, scene=None):
            asked.append((self.task, episode, scene))
            return SimpleNamespace(to_json=lambda: json.dumps({"task": self.task, "success": False, "steps": 1,
                                                               "timeouts": 0}))

    actions = SimpleNamespace(restart=lambda: None, chains={}, latencies=SimpleNamespace(summary=lambda: []))
    runner = ConditionRunner(None, actions, plan(500))
    runner._bridge = Bridge
    runner.run(Condition("none", False))
    assert asked == [("libero_10/2", e, (500, s)) for e, s in enumerate(DEV_INIT_STATES)] + \
        [("reach-v3", 5 + e, None) for e in range(5)]
    assert [purpose_of(s) for s in (0, 499, 500, 999, 1000, 1999)] == ["train"] * 2 + ["dev"] * 2 + ["test"] * 2
    with pytest.raises(ValueError, match="outside every range"):
        purpose_of(2000)


def test_a_libero_protocol_refuses_what_is_not_libero(tmp_path):
    with pytest.raises(ProtocolError, match="LIBERO tasks are named libero_10/<index>"):
        load(write_libero(tmp_path, tasks='["reach-v3"]'))
    with pytest.raises(ProtocolError, match="camera_placement is a Meta-World setting"):
        load(write_libero(tmp_path, extra='camera_placement = "lerobot"'))
    with pytest.raises(ProtocolError, match="render_quality must be one of default, fast"):
        load(write_libero(tmp_path, extra='render_quality = "pretty"'))
    with pytest.raises(ProtocolError, match="name camera or cameras, not both"):
        load(write_libero(tmp_path, extra='camera = "agentview"\ncameras = ["wrist"]'))
    with pytest.raises(ProtocolError, match="cameras must be a non-empty list"):
        load(write_libero(tmp_path, extra="cameras = []"))
    one = load(write_libero(tmp_path, extra='cameras = ["agentview"]\nrender_quality = "fast"'))
    assert one.cameras == ["agentview"] and one.render_quality == "fast"
    with pytest.raises(ProtocolError, match="benchmark must be one of metaworld, libero"):
        path = write_libero(tmp_path)
        path.write_text(path.read_text().replace('"libero"', '"robocasa"'))
        load(path)


def test_two_protocol_runs_compare_by_scene_and_refuse_other_scenes(tmp_path):
    """``crt_bridge.eval.compare`` on two protocol runs (their episode logs): paired by (task,
    episode), and refused when the scene hashes say the episodes were other scenes."""
    from crt_bridge.eval.compare import compare

    def run(name, successes, hashes):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "results.json").write_text(json.dumps({"protocol": {"name": name}, "summary": []}))
        lines = [json.dumps({"condition": c, "task": "t", "episode": e, "success": ok, "steps": 10, "wall_s": 1.0,
                             "scene_hash": hashes[e]})
                 for c, outcomes in successes.items() for e, ok in enumerate(outcomes)]
        (folder / "episodes.jsonl").write_text("\n".join(lines) + "\n")
        return folder

    a = run("a", {"lines+crt": [True] * 8 + [False] * 2}, "abcdefghij")
    b = run("b", {"lines": [False] * 8 + [True, False]}, "abcdefghij")
    row = next(line for line in compare(a, b).splitlines() if line.startswith("| lines+crt | lines |"))
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    # Episodes 0-7 only a succeeds, 8 only b, 9 neither: 8 against 1, exact McNemar p = 20/512.
    assert cells[2].startswith("8/10") and cells[3].startswith("1/10") and cells[4] == "1/10"
    assert cells[6] == "0.0391" and cells[8] == "n/a vs n/a", "a protocol run has no latency summary"
    assert cells[7] == "n/a", "logs from before hosts were recorded cannot say"
    other = run("c", {"lines": [False] * 10}, "abcdefghiz")
    with pytest.raises(SystemExit, match="ran other scenes"):
        compare(a, other)
    # With hosts recorded, the pairs that ran on one machine's numerics are counted.
    for folder, hosts in ((a, "x" * 10), (b, "x" * 7 + "yyy")):
        lines = [json.loads(line) for line in (folder / "episodes.jsonl").read_text().splitlines()]
        (folder / "episodes.jsonl").write_text("".join(json.dumps(r | {"host": hosts[r["episode"]]}) + "\n"
                                                       for r in lines))
    row = next(line for line in compare(a, b).splitlines() if line.startswith("| lines+crt | lines |"))
    assert [cell.strip() for cell in row.strip("|").split("|")][7] == "7/10"


def test_a_hosts_numerics_are_named_by_its_vector_extensions_and_libraries():
    """Two machines differing only in AVX-512 get two ids; a flag no kernel reads changes nothing."""
    from crt_bridge.eval.host import describe, host_id

    libraries = {"onnxruntime": "1.32.0", "torch": "2.9.0"}
    avx2 = "processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse4_1 avx avx2 fma hypervisor\n" \
           "processor\t: 1\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse4_1 avx avx2 fma hypervisor\n"
    description = describe(avx2, libraries)
    assert description == {"cpu": "AMD EPYC", "vector_extensions": ["sse4_1", "avx", "avx2", "fma"],
                           "libraries": libraries}
    assert host_id(describe(avx2.replace("hypervisor", "vmx"), libraries)) == host_id(description)
    assert host_id(describe(avx2.replace("avx2", "avx2 avx512f"), libraries)) != host_id(description)
    assert host_id(describe(avx2, libraries | {"torch": "2.9.1"})) != host_id(description)


def test_results_count_each_hosts_episodes_and_the_table_names_the_split_conditions():
    from crt_bridge.eval.protocol_run import hosts_of

    records = ([{"condition": "clean", "task": "t", "episode": e, "success": True, "host": "aaa"} for e in range(3)]
               + [{"condition": "noise", "task": "t", "episode": e, "success": True, "host": "aaa" if e else "bbb"}
                  for e in range(3)])
    described = {"aaa": {"cpu": "A", "vector_extensions": ["avx2"]}, "bbb": {"cpu": "B", "vector_extensions": []}}
    hosts = hosts_of(records, described)
    assert hosts == {"hosts": {"aaa": {"cpu": "A", "vector_extensions": ["avx2"], "episodes": {"clean": 3, "noise": 2}},
                               "bbb": {"cpu": "B", "vector_extensions": [], "episodes": {"noise": 1}}}}
    assert hosts_of(records + [{"condition": "clean", "task": "t", "episode": 9, "success": True}], described)[
        "episodes_without_host"] == 1
    assert hosts_of([{"condition": "clean", "task": "t", "episode": 0, "success": True}], {}) == {
        "episodes_without_host": 1}
    summary = summarize(["clean", "noise"], records)
    results = {"protocol": {"name": "p", "purpose": "dev", "tasks": ["t"], "episodes_per_task": 3,
                            "scene_seeds": [500], "max_steps": 10, "size": 64},
               "protocol_sha256": "ab" * 32, "git_revision": "abc", "summary": summary, "timeouts": 0, "episodes": 6}
    table = markdown(results | hosts)
    assert ("Hosts: `aaa` (A; avx2): 5 episodes; `bbb` (B; none listed): 1 episodes. Episodes paired across hosts "
            "may differ by rounding alone; conditions split between hosts: noise.") in table
    assert "Host" not in markdown(results), "a log from before hosts were recorded says nothing"


def test_the_bars_say_which_are_met_and_by_how_many_episodes_a_miss_falls_short():
    from crt_bridge.eval.bars import markdown as bars_markdown
    from crt_bridge.eval.bars import verdicts

    # The shipped Meta-World test run: five of six met; noise 97/150 where 0.9 x 110/150 needs 99.
    results = json.loads((REPO / "results" / "metaworld-mt10near-crt-test" / "results.json").read_text())
    judged = {v.cell: v for v in verdicts(results)}
    assert [v.cell for v in judged.values() if not v.met] == ["gaussian-noise:0.2+crt"]
    noise = judged["gaussian-noise:0.2+crt"]
    assert (noise.k, noise.needed, noise.test_required) == (97, 99, False)
    # 99/150 over 110/150 is 0.9 up to rounding: met, not missed by a float.
    assert judged["horizontal-lines:0.5+crt"].needed == 99
    assert judged["water-drops+crt"].test_required  # 98/150 is x0.89 of clean
    table = bars_markdown(results)
    assert "| gaussian-noise:0.2+crt | 100/150 (×0.91) | 97/150 | **0.88** | ≥ 0.9 | 99 |" in table
    assert "**no**, by 2 episodes |" in table and table.endswith("5 of 6 bars met.\n")

    # A restored cell at its ratio bar whose gain is chance does not count.
    records = []
    for episode in range(20):
        records.append({"condition": "clean", "task": "t", "episode": episode, "success": episode < 10})
        records.append({"condition": "water-drops", "task": "t", "episode": episode, "success": episode < 8})
        records.append({"condition": "water-drops+crt", "task": "t", "episode": episode, "success": episode < 9})
    drops = verdicts({"summary": summarize(["clean", "water-drops", "water-drops+crt"], records)})
    assert len(drops) == 1 and drops[0].ratio_met and drops[0].test_required and not drops[0].met
    with pytest.raises(ValueError, match="clean"):
        verdicts({"summary": summarize(["water-drops"], records[1::3])})

"""Table I maths (crt_bridge.eval.table): success rates, relative Δ, the layout, the conditions."""

import pytest

from crt_bridge.eval.table import PAPER_CORRUPTIONS, delta, markdown_table, paper_conditions, success_rate, table_rows


def test_delta_is_relative_to_the_clean_baseline_like_the_paper():
    # Table I, pi0.5 on LIBERO-10: 90 % clean, 65 % centered square -> -27.78 %; 2 % lines -> -97.78 %.
    assert delta(65.0, 90.0) == pytest.approx(-27.78, abs=0.005)
    assert delta(2.0, 90.0) == pytest.approx(-97.78, abs=0.005)
    assert delta(89.0, 90.0) == pytest.approx(-1.11, abs=0.005)
    assert delta(50.0, 0.0) is None and delta(None, 90.0) is None


def test_success_rate():
    assert success_rate([{"success": True}, {"success": False}, {"success": True}, {"success": True}]) == 75.0
    assert success_rate([]) is None


def test_conditions_cover_clean_and_each_corruption_with_and_without_restoration():
    conditions = paper_conditions()
    names = [c.name for c in conditions]
    assert len(conditions) == 12 and len(set(names)) == 12
    assert names[:2] == ["clean", "clean+crt"]
    for spec, _ in PAPER_CORRUPTIONS:
        assert spec in names and f"{spec}+crt" in names
    keys = {c.name: c.input_key for c in conditions}
    assert keys["clean"] == "robot/cam/raw" and keys["clean+crt"] == "robot/cam/restored"
    assert keys["water-drops"] == "robot/cam/corrupted" and keys["water-drops+crt"] == "robot/cam/restored"


def test_table_rows_and_markdown_layout():
    rates = {"clean": 80.0, "clean+crt": 70.0, "centered-square": 40.0, "centered-square+crt": 60.0}
    rows = table_rows(rates)
    assert rows["plain"][0] == (80.0, None)
    assert rows["crt"][0] == (70.0, pytest.approx(-12.5))
    assert rows["plain"][1] == (40.0, pytest.approx(-50.0))
    assert rows["crt"][1] == (60.0, pytest.approx(-25.0))
    text = markdown_table(rates, benchmark="Meta-World", model="p")
    lines = text.strip().splitlines()
    assert len(lines) == 4
    header = lines[0].split("|")
    assert len(header) - 2 == 2 + 2 * 6  # benchmark, model, (SR, Δ) x (baseline + five corruptions)
    plain, crt = lines[2], lines[3]
    assert "| p |" in plain and "| p + CRT |" in crt
    assert "**80.0%** | --" in plain  # the baseline has no Δ; the better SR of a column is bold
    assert "**60.0%** | -25.00%" in crt and "40.0% | -50.00%" in plain
    assert plain.count("n/a") == 8  # four corruptions not run: SR and Δ each


def test_a_gated_run_adds_its_own_row_against_the_same_clean_baseline():
    rates = {"clean": 80.0, "clean+crt": 60.0, "water-drops": 40.0, "water-drops+crt": 50.0}
    gated = {"clean+crt": 80.0, "water-drops+crt": 60.0}
    table = markdown_table(rates, benchmark="Meta-World", model="p", gated=gated)
    lines = table.splitlines()
    assert [line.split(" | ")[1] for line in lines[2:]] == ["p", "p + CRT", "p + CRT (gated)"]
    gated_cells = lines[4].split(" | ")
    # Baseline column: the gated clean run ties the plain baseline (both bold), Δ 0 against it.
    assert gated_cells[2:4] == ["**80.0%**", "+0.00%"]
    assert lines[2].split(" | ")[2] == "**80.0%**"
    # Water drops is the last column: 60 % beats 40 % and 50 %, Δ (60 - 80) / 80.
    assert gated_cells[-2:] == ["**60.0%**", "-25.00% |"]
    assert "**" not in lines[3].split(" | ")[-2]


def test_without_a_gated_run_the_table_keeps_two_rows():
    table = markdown_table({"clean": 50.0}, benchmark="Meta-World", model="p")
    assert len(table.splitlines()) == 4

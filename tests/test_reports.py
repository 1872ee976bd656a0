"""The generalization report's comparison with the reference heuristic, on results made up for it."""

from __future__ import annotations

from fv_sb3.analysis.reports import reference_gaps


def _run(rewards: list[float]) -> dict:
    return {"per_episode": [{"episode_reward": r, "completion_rate": 50.0} for r in rewards]}


def _results(learned: dict[str, list[list[float]]], heuristic: dict[str, list[float]]) -> dict:
    """``res`` as ``ablation.load_results`` gives it: ``learned`` per preset, one list of rewards per seed."""
    train = {"ippo": {s: _run(r) for s, r in enumerate(learned["mix:easy,hard"])}}
    transfer = {"ippo": {ev: {s: _run(r) for s, r in enumerate(seeds)} for ev, seeds in learned.items() if ev != "mix:easy,hard"}}
    return {"train": train, "transfer": transfer, "heuristic": {"mmde": _run(heuristic["mix:easy,hard"])},
            "transfer_heuristic": {"mmde": {ev: _run(r) for ev, r in heuristic.items() if ev != "mix:easy,hard"}}}


RES = _results(
    learned={"mix:easy,hard": [[10, 12], [11, 13]], "easy": [[100, 101], [102, 103], [99, 104]], "hard": [[-5, -6], [-7, -4]]},
    heuristic={"mix:easy,hard": [10, 14, 8, 12], "easy": [50, 51, 49], "hard": [20, 21, 19, 22]},
)


def test_reference_gaps_mark_each_preset_by_where_its_interval_lies():
    lines = reference_gaps(RES, "mix:easy,hard", ["mix:easy,hard", "easy", "hard"], ["ippo"], reps=500)
    row = next(line for line in "\n".join(lines).splitlines() if line.startswith("| `ippo`"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[0] == "`ippo`"
    assert cells[1].startswith("+0 [") and cells[1].endswith("·")  # 11.5 against 11: the interval holds zero
    assert cells[2].startswith("+52 [") and cells[2].endswith("▲")  # every seed far above
    assert cells[3].startswith("-26 [") and cells[3].endswith("▼")  # every seed far below
    assert cells[4:] == ["2 of 3", "1 of 3"]  # mean at least the heuristic's on two presets, interval above zero on one
    assert any("Against" in line and "`mmde`" in line for line in lines)


def test_reference_gaps_leave_a_missing_cell_out_of_the_counts():
    res = _results(learned={"mix:easy,hard": [[10, 12]], "easy": [[100, 101]]}, heuristic={"mix:easy,hard": [10, 14], "easy": [50, 51]})
    lines = reference_gaps(res, "mix:easy,hard", ["mix:easy,hard", "easy", "hard"], ["ippo"], reps=200)
    row = next(line for line in "\n".join(lines).splitlines() if line.startswith("| `ippo`"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == "—" and cells[4:] == ["1 of 2", "1 of 2"]  # 11 against 12 on the mixture, 100.5 against 50.5 on easy


def test_reference_gaps_are_empty_without_a_reference_heuristic():
    assert reference_gaps({**RES, "transfer_heuristic": {}}, "mix:easy,hard", ["mix:easy,hard"], ["ippo"]) == []


def test_the_papers_values_stand_beside_ours_only_on_its_scenario_and_fleet():
    from pathlib import Path

    from fv_sb3.analysis.reports import paper_applies

    assert paper_applies("network_aware") and paper_applies("network_aware", {"env_overrides": {"n_drones": 4}})
    assert not paper_applies("network_aware", {"env_overrides": {"n_drones": 8}})
    assert not paper_applies("paper_network_aware") and not paper_applies("mix:reference")
    reports = Path(__file__).resolve().parents[1] / "reports"
    assert "| 83.3 (83.3) |" in (reports / "network_aware" / "table3.md").read_text()
    for study in ("paper_network_aware", "mix_reference"):
        text = (reports / study / "table3.md").read_text()
        assert "(83.3)" not in text and "do not apply here" in text, study

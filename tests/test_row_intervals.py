"""The intervals table of a study's rows beside the record's: its numbers are the stratified bootstrap of the saved
episodes, cloned actors alike share one line, and the script's option errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tuning_fakes import load_script

from fv_sb3.analysis.intervals import interval_rows, intervals_table
from fv_sb3.analysis.stats import stratified_bootstrap_ci
from fv_sb3.analysis.tradeoff import KPIS

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "reports"
SCENARIO = "paper_network_aware"


def _episodes(rng: np.random.Generator, n: int = 4) -> list[dict]:
    return [{"completion_rate": float(c), "on_time_rate": float(c) - 1.0, "battery_usage": float(b)}
            for c, b in zip(rng.integers(30, 60, n), rng.integers(50, 90, n))]


def _study(root: Path, rows: dict[str, dict[int, list[dict]]], clones: dict[tuple[str, int], list[dict]]) -> Path:
    """A study folder holding ``rows`` (row -> seed -> episodes) and the cloned actors' held-out episodes."""
    for m, seeds in rows.items():
        for s, eps in seeds.items():
            folder = root / SCENARIO / "runs" / f"{m}_s{s}"
            (folder / "train").mkdir(parents=True)
            job = {"kind": "train", "method": m, "scenario": SCENARIO, "seed": s, "folder": str(folder)}
            kpis = {"episodes": len(eps), "seed": s, "completion_rate": 0.0, "episode_reward_mean": 0.0}
            (folder / "result.json").write_text(json.dumps({"status": "finished", "job": job, "kpis": kpis, "per_episode": eps}))
            if (m, s) in clones:
                (folder / "train" / "imitation.json").write_text(json.dumps({"held_out": {"per_episode": clones[m, s]}}))
    return root


def _direct(strata: list[list[dict]]) -> dict[str, tuple[float, float, float]]:
    out = {}
    for k in KPIS:
        arrays = [np.array([e[k] for e in s]) for s in strata]
        out[k] = (float(np.concatenate(arrays).mean()), *stratified_bootstrap_ci(arrays, statistic=np.mean, reps=300, seed=0))
    return out


def test_rows_are_the_stratified_bootstrap_of_the_saved_episodes(tmp_path):
    rng = np.random.default_rng(3)
    a = {s: _episodes(rng) for s in (0, 1)}
    b = {s: _episodes(rng) for s in (0, 1)}
    clone = {s: _episodes(rng) for s in (0, 1)}
    src = _study(tmp_path, {"mappo+bc_a": a, "mappo+bc_b": b},
                 {**{("mappo+bc_a", s): clone[s] for s in a}, **{("mappo+bc_b", s): clone[s] for s in b}})
    rows = interval_rows(src, RECORD, SCENARIO, cloned=True, methods=["mmde", "planner"], reps=300)
    labels = [r["row"] for r in rows]
    assert labels == ["`mappo` (record, seeds 0-4)", "`mappo`, seeds 0,1", "cloned actor, before PPO (`mappo+bc_a`, `mappo+bc_b`)",
                      "`mappo+bc_a`", "`mappo+bc_b`", "`mmde`", "`planner`"]
    recorded = [json.loads((RECORD / SCENARIO / "runs" / f"mappo_s{s}" / "result.json").read_text())["per_episode"]
                for s in range(5)]
    planner = json.loads((RECORD / SCENARIO / "runs" / "planner" / "result.json").read_text())["per_episode"]
    expected = [_direct(recorded), _direct(recorded[:2]), _direct(list(clone.values())), _direct(list(a.values())),
                _direct(list(b.values())), None, _direct([planner])]
    for row, want in zip(rows, expected):
        for k in KPIS if want else ():
            assert (row[k], row[f"{k}_low"], row[f"{k}_high"]) == want[k], (row["row"], k)
    table = intervals_table(rows)
    assert "| `mappo`, seeds 0,1 |" in table and table.rstrip().endswith("| 30 |")
    assert "| 2 x 4 |" in table and "| 5 x 10 |" in table


def test_clones_that_differ_get_a_line_each_and_a_run_without_cloning_none(tmp_path):
    rng = np.random.default_rng(4)
    rows = {m: {0: _episodes(rng)} for m in ("mappo+x", "mappo+y", "mappo+z")}
    src = _study(tmp_path, rows, {("mappo+x", 0): _episodes(rng), ("mappo+y", 0): _episodes(rng)})
    got = [r["row"] for r in interval_rows(src, RECORD, SCENARIO, cloned=True, methods=[], reps=50) if r["kind"] == "cloned"]
    assert got == ["cloned actor, before PPO (`mappo+x`)", "cloned actor, before PPO (`mappo+y`)"]


def test_the_script_prints_and_writes_the_table(tmp_path, capsys):
    out = tmp_path / "t.md"
    code = load_script("experiments/row_intervals.py").main(
        ["--from", str(RECORD), "--rows", "mappo+mo_t2_efficient", "--base", "mappo", "--seeds", "0-2",
         "--methods", "none", "--bootstrap-reps", "50", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0 and printed == out.read_text()
    assert [line.split(" |")[0] for line in printed.splitlines()[2:]] == [
        "| `mappo` (record, seeds 0-4)", "| `mappo`, seeds 0-2", "| `mappo+mo_t2_efficient`"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--from", "{t}"], "--from"),
        (["--from", "reports", "--scenario", "moon"], "--scenario 'moon' is not allowed"),
        (["--from", "reports", "--scenario", "easy"], "holds no study of easy"),
        (["--from", "reports", "--rows", "mappo+nope"], "--rows: mappo+nope not among"),
        (["--from", "reports", "--methods", "nope"], "--methods: nope not among"),
        (["--from", "reports", "--rows", "mappo", "--seeds", "7"], "--seeds 7"),
        (["--from", "reports", "--rows", "mappo", "--cloned"], "--cloned: no run of mappo"),
        (["--from", "reports", "--bootstrap-reps", "0"], "--bootstrap-reps 0"),
        (["--from", "reports", "--out", "{t}"], "is a folder"),
    ],
)
def test_bad_options_are_refused(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(SystemExit) as exc:
        load_script("experiments/row_intervals.py").main([a.format(t=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and len(err.strip().splitlines()) == 3
    assert "Traceback" not in err

"""experiments/ablation.py end to end: results that know their settings, refusals before any work, reports of the
grid asked for, a policy of the user's own, the record check, and the committed record rebuilt byte for byte."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import preloaded
import pytest

from fv_sb3.analysis.record import CellDiff, compare_to_record

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "ablation.py"
TESTS = Path(__file__).resolve().parent
POLICY = "user_policies:EdgeWhenConnected"
GRID = ["--quick", "--methods", "mappo,onboard", "--policy", POLICY]
"""A small --quick grid: onboard, the user's policy, mappo on seeds 0 and 1, and mappo's transfers to easy."""
OPTS = ["--jobs", "2", "--no-progress", "--no-figures"]


def _run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return preloaded.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env,
                          timeout=timeout)


def _rows(path: Path, key: str = "method") -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {r[key]: r for r in csv.DictReader(f)}


def _snapshot(root: Path) -> dict[str, tuple[bytes, int]]:
    """Every file's bytes and time, but the folder locks' (``.lock``: taken and released by each command)."""
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".lock"}


@pytest.fixture(scope="module")
def grid_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("grid") / "out"
    p = _run(*GRID, "--out", str(out), *OPTS)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert "6 ran, 0 skipped" in p.stdout
    return out


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def test_results_record_their_settings_and_the_users_policy_is_a_row(grid_out):
    root = grid_out / "network_aware"
    train = json.loads((root / "runs" / "mappo_s0" / "result.json").read_text())
    s = train["settings"]
    assert (s["kind"], s["method"], s["seed"], s["env_steps"], s["episodes"], s["eval_seed_base"]) == (
        "train", "mappo", 0, 2048, 3, 10_000)
    assert s["fast"] is True and s["hyperparams"]["n_steps"] > 0 and len(s["hyperparams_sha256"]) == 64
    assert set(train["code"]) == {"fv_sb3", "git_commit"}
    mine = json.loads((root / "runs" / "edge_when_connected" / "result.json").read_text())
    assert mine["settings"]["policy"] == POLICY and mine["settings"]["episodes"] == 5
    table = _rows(root / "table3.csv")
    assert list(table) == ["onboard", "edge_when_connected", "mappo"]  # a policy of your own: a heuristic row
    assert float(table["edge_when_connected"]["decision_actions.edge"]) > 0
    with (root / "stats.csv").open() as f:
        assert {r["method"] for r in csv.DictReader(f)} == {"onboard", "mappo", "edge_when_connected"}


def test_other_settings_are_refused_naming_them_and_nothing_changes(grid_out):
    before = _snapshot(grid_out)
    p = _run("--quick", "--env-steps", "8192", "--episodes", "5", "--out", str(grid_out), *OPTS)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "env_steps 2048 (recorded) vs 8192 (asked)" in p.stderr
    assert "episodes 3 (recorded) vs 5 (asked)" in p.stderr
    assert "runs/mappo_s0" in p.stderr and "--overwrite" in p.stderr and "another --out" in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) <= 3
    assert _snapshot(grid_out) == before


def test_overwrite_redoes_the_jobs_of_other_settings(grid_out, tmp_path):
    out = _copy(grid_out, tmp_path)
    p = _run(*GRID, "--seeds", "0", "--env-steps", "8192", "--episodes", "5", "--overwrite", "--out", str(out), *OPTS)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert "2 ran (2 redone" in p.stdout and "2 skipped" in p.stdout  # mappo s0 and its transfer
    res = json.loads((out / "network_aware" / "runs" / "mappo_s0" / "result.json").read_text())
    assert res["settings"]["env_steps"] == 8192 and len(res["per_episode"]) == 5
    assert res["train"]["how"] == "trained" and res["train"]["env_steps"] >= 8192


def test_report_only_reports_only_the_seeds_asked_for(grid_out, tmp_path):
    out = _copy(grid_out, tmp_path)
    p = _run("--report-only", "--quick", "--seeds", "0", "--out", str(out), "--compare-to", str(grid_out), *OPTS)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    table = _rows(out / "network_aware" / "table3.csv")
    assert list(table) == ["onboard", "edge_when_connected", "mappo"]  # the recorded methods and policy
    assert (table["mappo"]["seeds"], table["mappo"]["episodes"]) == ("1", "3")
    gen = [r for r in _rows(out / "network_aware" / "generalization.csv", "eval_scenario").values()]
    assert all(r["seeds"] == "1" for r in gen if r["method"] == "mappo")
    # one seed against the two-seed record: nothing to judge, said in one line, and no cell compared
    assert "record check: not comparable: seeds 1 vs 2 (" in p.stdout
    detail = (out / "network_aware" / "record_check.md").read_text()
    assert "# Record check: not comparable" in detail and "  mappo: " not in detail and "OUTSIDE" not in detail


def test_report_only_under_other_settings_or_bootstrap_reps_is_refused(grid_out):
    before = _snapshot(grid_out)
    p = _run("--report-only", "--out", str(grid_out), *OPTS)
    assert p.returncode == 2 and "env_steps 2048 (recorded) vs 200000 (asked)" in p.stderr, p.stderr
    p = _run("--report-only", "--quick", "--bootstrap-reps", "300", "--out", str(grid_out), *OPTS)
    assert p.returncode == 2 and "--bootstrap-reps 300" in p.stderr and "200 replications" in p.stderr, p.stderr
    assert _snapshot(grid_out) == before


def test_an_identical_rerun_reports_identical(grid_out, tmp_path):
    out = _copy(grid_out, tmp_path)
    p = _run(*GRID, "--out", str(out), "--compare-to", str(grid_out), *OPTS)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "0 ran, 6 skipped (finished before)" in p.stdout
    assert "record check: reproduced (" in p.stdout and "cells identical; detail in" in p.stdout


def test_a_record_check_that_is_not_consistent_fails_the_command(grid_out, tmp_path):
    out, record = _copy(grid_out, tmp_path / "run"), _copy(grid_out, tmp_path / "record")
    _edit(record / "network_aware" / "table3.csv", ("onboard",), "completion_rate", "50")
    p = _run("--report-only", "--quick", "--out", str(out), "--compare-to", str(record), *OPTS)
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-2000:]
    verdict = [ln for ln in p.stdout.splitlines() if ln.startswith("record check:")]
    assert len(verdict) == 1 and verdict[0].startswith("record check: NOT consistent (heuristics 1/2 identical")
    assert "onboard: completion_rate" in (out / "network_aware" / "record_check.md").read_text()


def test_a_grid_of_the_other_math_mode_is_refused_and_a_portable_grid_records_its_mode(grid_out, tmp_path):
    before = _snapshot(grid_out)
    p = _run(*GRID, "--portable-math", "--out", str(grid_out), *OPTS)
    assert p.returncode == 2 and 'math_mode "fast" (recorded) vs "portable" (asked)' in p.stderr, p.stderr
    assert _snapshot(grid_out) == before
    out = tmp_path / "portable"
    p = _run("--quick", "--methods", "mappo", "--seeds", "0", "--generalization", "none", "--env-steps", "1024",
             "--portable-math", "--out", str(out), *OPTS)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    res = json.loads((out / "network_aware" / "runs" / "mappo_s0" / "result.json").read_text())
    assert res["settings"]["math_mode"] == "portable" and res["machine"]["mkl_cbwr"] == "COMPATIBLE"


@pytest.fixture
def bad_files(tmp_path) -> dict[str, Path]:
    files = {"file": tmp_path / "a_file", "yaml_syntax": tmp_path / "syntax.yml"}
    files["file"].write_text("x")
    files["yaml_syntax"].write_text("default: [1, 2\n")
    return files


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--metods", "mappo"], "--metods"),
        (["--out", "{file}/sub"], "--out '{file}/sub' lies under {file}"),
        (["--hyperparams", "{yaml_syntax}"], "--hyperparams '{yaml_syntax}'"),
        (["--policy", "user_policies:NoAct"], "--policy 'user_policies:NoAct'"),
    ],
    ids=["typo", "out-under-file", "hyperparams-syntax", "policy-protocol"],
)
def test_bad_inputs_are_refused_before_any_work(argv, named, bad_files, tmp_path):
    """In a subprocess: exit 2, one message naming the option, no traceback (more cases in-process in test_ablation)."""
    fill = {k: str(v) for k, v in bad_files.items()}
    argv = [a.format(**fill) for a in argv]
    out = ["--out", str(tmp_path / "o")] if "--out" not in argv else []
    p = _run("--methods", "mappo", "--no-progress", *argv, *out, timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert named.format(**fill) in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) <= 3, p.stderr
    assert not (tmp_path / "o").exists() and p.stdout == ""


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in any folder")
def test_an_unwritable_out_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    p = _run("--out", str(locked / "o"), "--no-progress", timeout=120)
    assert p.returncode == 2 and "not writable" in p.stderr and "Traceback" not in p.stderr


# ---- the record check -----------------------------------------------------------------------------


RECORD = ROOT / "reports" / "network_aware"


def _run_copy(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    run.mkdir(parents=True)
    for name in ("table3.csv", "stats.csv"):
        shutil.copy(RECORD / name, run / name)
    return run


def _edit(path: Path, key: tuple[str, ...], column: str, value: str, keys: tuple[str, ...] = ("method",)) -> None:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if tuple(r[k] for k in keys) == key:
            r[column] = value
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def test_the_record_check_says_reproduced_for_the_record(tmp_path):
    check = compare_to_record(_run_copy(tmp_path), RECORD)
    assert check is not None and check.identical and not check.differ and check.cells > 400
    assert check.verdict == "reproduced"
    assert check.summary() == f"record check: reproduced ({check.cells} of {check.cells} cells identical)"


@pytest.mark.parametrize(("table_edit", "iqm", "verdict"), [
    (("mappo", "completion_rate", "77.25"), None, "consistent"),  # a float of a learned row, its IQM inside
    (("mappo", "completion_rate", "77.25"), "99", "NOT consistent"),  # the IQM outside the record's interval
    (("mmde", "completion_rate", "58.5"), None, "NOT consistent"),  # a heuristic row: the simulator moved
])
def test_the_record_check_verdict(tmp_path, table_edit, iqm, verdict):
    run = _run_copy(tmp_path)
    _edit(run / "table3.csv", (table_edit[0],), *table_edit[1:])
    if iqm is not None:
        _edit(run / "stats.csv", ("completion_rate", "mappo"), "iqm", iqm, keys=("metric", "method"))
    check = compare_to_record(run, RECORD)
    assert check.verdict == verdict
    line = check.summary(run / "record_check.md")
    assert line.startswith(f"record check: {verdict} (heuristics ") and "learned IQMs" in line
    assert "record made on " in line and line.endswith(f"detail in {run / 'record_check.md'})")
    assert f"# Record check: {verdict}" in check.markdown("python experiments/ablation.py")


def _train_result(folder: Path, env_steps: int) -> None:
    (folder / "runs" / "mappo_s0").mkdir(parents=True)
    data = {"job": {"kind": "train", "method": "mappo", "seed": 0}, "settings": {"env_steps": env_steps}}
    (folder / "runs" / "mappo_s0" / "result.json").write_text(json.dumps(data))


def test_a_run_of_another_budget_is_not_comparable(tmp_path):
    run, record = _run_copy(tmp_path / "a"), _run_copy(tmp_path / "b")
    _train_result(run, 2048)
    _train_result(record, 200_000)
    check = compare_to_record(run, record)
    assert check.verdict == "not comparable" and check.cells == 0 and not check.intervals
    assert check.summary().startswith("record check: not comparable: budget 2 048 vs 200 000 env steps (")


def test_a_run_whose_rows_the_record_does_not_hold_is_not_comparable(tmp_path):
    run = tmp_path / "variants"
    run.mkdir()
    shutil.copy(ROOT / "reports" / "variants" / "network_aware" / "table3.csv", run / "table3.csv")
    check = compare_to_record(run, RECORD)
    assert check.verdict == "not comparable" and check.cells == 0
    assert check.summary().startswith("record check: not comparable: no row in common (")


def test_the_record_check_names_a_perturbed_cell_with_its_difference(tmp_path):
    run = _run_copy(tmp_path)
    recorded = _rows(RECORD / "table3.csv")["mappo"]["completion_rate"]
    with (RECORD / "stats.csv").open() as f:
        interval = next(r for r in csv.DictReader(f) if (r["metric"], r["method"]) == ("completion_rate", "mappo"))
    perturbed = f"{float(recorded) + 1:g}"
    _edit(run / "table3.csv", ("mappo",), "completion_rate", perturbed)
    _edit(run / "stats.csv", ("completion_rate", "mappo"), "iqm", "99", keys=("metric", "method"))
    check = compare_to_record(run, RECORD)
    assert not check.identical and check.verdict == "NOT consistent"
    assert check.differ == [CellDiff("mappo", "completion_rate", perturbed, recorded)]
    assert check.differ[0].delta == pytest.approx(1.0)
    text = "\n".join(check.lines())
    assert "1 of" in text and f"mappo: completion_rate {perturbed} (record {recorded}, +1" in text
    intervals = {(c.method, c.metric): c for c in check.intervals}
    assert not intervals["mappo", "completion_rate"].inside and intervals["mappo", "episode_reward"].inside
    low, high = float(interval["iqm_low"]), float(interval["iqm_high"])
    assert f"mappo completion_rate: IQM 99 OUTSIDE [{low:.4g}, {high:.4g}]" in text
    assert set(m for m, _ in intervals) == {"ippo", "cppo", "mappo"}


def test_the_record_check_lists_rows_outside_the_grid_without_calling_them_differences(tmp_path):
    run = _run_copy(tmp_path)
    with (run / "table3.csv").open() as f:
        lines = [ln for ln in f if not ln.startswith("cppo,")]
    (run / "table3.csv").write_text("".join(lines))
    check = compare_to_record(run, RECORD)
    assert check.identical and check.only_record == ["cppo"] and check.verdict == "reproduced"
    assert "not in this run (not in its grid): cppo" in "\n".join(check.lines())


# ---- the committed record, rebuilt -------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["network_aware", pytest.param("paper_network_aware", marks=pytest.mark.slow)])
def test_report_only_rebuilds_the_committed_record_byte_for_byte(scenario, tmp_path):
    out = tmp_path / "reports"
    shutil.copytree(ROOT / "reports" / scenario, out / scenario)
    p = _run("--report-only", "--scenario", scenario, "--out", str(out), "--compare-to", "none", "--no-figures",
             timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    names = ["table3.csv", "table3.md", "stats.csv", "stats.md", "generalization.csv", "generalization.md"]
    for name in (n for n in names if (ROOT / "reports" / scenario / n).exists()):
        assert (out / scenario / name).read_bytes() == (ROOT / "reports" / scenario / name).read_bytes(), name

"""TensorBoard dashboards read through a live server of the installed package: a run's layout and HParams
session, a tuning study's sessions (one per trial), the ablation grid's board; and the event files of each."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import optuna
import preloaded
import pytest
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
from tensorboard_api import TensorBoard

from fv_sb3.dashboards.grid import GRID_KPIS
from fv_sb3.dashboards.study import write_study_board
from fv_sb3.training.session import TrainConfig, resume, train

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("dashboards")  # one worker builds the module's runs, studies and grid once
TINY = dict(n_envs=2, eval_freq=512, eval_episodes=2, checkpoint_freq=0, progress_bar=False, torch_threads=1)


def _py(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    p = preloaded.run([sys.executable, *args], cwd=ROOT, timeout=timeout)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    return p


def _tags(folder: Path) -> list[str]:
    """Every summary tag of the event files in ``folder`` (not its sub-folders), in file order."""
    out = []
    for path in sorted(folder.glob("*tfevents*")):
        for event in EventFileLoader(str(path)).Load():
            out += [v.tag for v in event.summary.value]
    return out


def _by_run(groups: list[dict]) -> dict[str, dict]:
    return {s["name"]: {**g, "status": s["status"]} for g in groups for s in g["sessions"]}


def _metric(session: dict, tag: str) -> float | None:
    return next((m["value"] for m in session["metricValues"] if m["name"]["tag"] == tag), None)


# ---- a training run ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``runs/demo`` trained by the documented command (tiny budget), ``runs/extended`` trained then extended by
    a resumed session, ``quiet/no_tb`` trained without TensorBoard."""
    root = tmp_path_factory.mktemp("runs")
    _py("experiments/train.py", "--method", "mappo", "--env-steps", "1024", "--n-envs", "2", "--eval-freq", "512",
        "--eval-episodes", "2", "--run-dir", str(root / "runs" / "demo"), "--no-progress-bar")
    train(TrainConfig(method="ippo", env_steps=512, seed=1, run_dir=str(root / "runs" / "extended"), **TINY), command=["t"])
    resume(root / "runs" / "extended", env_steps=1024, extend=True, progress_bar=False, command=["t"])
    train(TrainConfig(method="mappo", env_steps=512, run_dir=str(root / "quiet" / "no_tb"), tensorboard=False, **TINY),
          command=["t"])
    return root


@pytest.fixture(scope="module")
def run_board(runs):
    with TensorBoard(runs / "runs") as tb:
        tb.wait_for(lambda t: len(t.session_groups()) >= 2)
        yield tb


def test_a_run_has_scalars_custom_scalars_and_hparams_active(run_board):
    plugins = run_board.plugins()
    assert all(plugins[p]["enabled"] for p in ("scalars", "custom_scalars", "hparams")), plugins


def test_a_runs_layout_lists_the_kpi_charts_by_name(run_board):
    cats = {c["title"]: {ch["title"]: ch for ch in c["chart"]} for c in run_board.layout()["category"]}
    held_out = next(charts for title, charts in cats.items() if title.startswith("held-out KPIs"))
    training = next(charts for title, charts in cats.items() if title.startswith("training KPIs"))
    assert any(t.startswith("PPO losses") for t in cats)
    for charts in (held_out, training):
        assert {"completion", "battery", "on-time", "latency", "action shares", "team episode reward"} <= {
            word for word in ("completion", "battery", "on-time", "latency", "action shares", "team episode reward")
            if any(t.startswith(word) for t in charts)}
    band = held_out["team episode reward (held-out)"]["margin"]["series"][0]
    assert band == {"value": "eval/episode_reward_mean", "lower": "eval/episode_reward_mean_minus_std",
                    "upper": "eval/episode_reward_mean_plus_std"}
    # every tag the layout names is one the run logged
    tags = set(run_board.get("data/plugin/scalars/tags")["demo"])
    assert {band["value"], band["lower"], band["upper"], "eval/completion_rate", "kpi/battery_usage",
            "train/value_loss"} <= tags


def test_the_reward_band_is_mean_minus_and_plus_std_and_not_in_progress_csv(runs, run_board):
    def last(tag):
        return run_board.get(f"data/plugin/scalars/scalars?run=demo&tag={tag}")[-1][2]

    mean, std = last("eval/episode_reward_mean"), last("eval/episode_reward_std")
    assert last("eval/episode_reward_mean_minus_std") == pytest.approx(mean - std, rel=1e-5, abs=1e-3)
    assert last("eval/episode_reward_mean_plus_std") == pytest.approx(mean + std, rel=1e-5, abs=1e-3)
    header = (runs / "runs" / "demo" / "progress.csv").read_text().splitlines()[0]
    assert "minus_std" not in header and "final_eval" not in header and "eval/completion_rate" in header


@pytest.mark.parametrize("run", ["demo", "extended"])
def test_a_runs_scalars_are_indexed_by_env_steps_like_eval_csv(runs, run_board, run):
    import csv

    with (runs / "runs" / run / "eval.csv").open() as f:
        steps = [int(r["env_steps"]) for r in csv.DictReader(f)]
    held_out = [s for _, s, _ in run_board.get(f"data/plugin/scalars/scalars?run={run}&tag=eval/completion_rate")]
    assert held_out == steps and steps[-1] == 1024
    trained = [s for _, s, _ in run_board.get(f"data/plugin/scalars/scalars?run={run}&tag=train/value_loss")]
    assert trained == sorted(set(trained)) and trained[-1] == 1024  # each step once, the resumed run included


def test_each_run_is_one_hparams_session_with_its_settings_and_final_kpis(runs, run_board):
    sessions = _by_run(run_board.session_groups())
    assert set(sessions) == {"demo", "extended"}  # the extended run did not start a second session
    demo, ext = sessions["demo"], sessions["extended"]
    assert demo["hparams"]["method"] == "mappo" and demo["hparams"]["scenario"] == "network_aware"
    assert demo["hparams"]["seed"] == 0 and ext["hparams"]["seed"] == 1 and ext["hparams"]["method"] == "ippo"
    assert demo["hparams"]["hp.actor_lr"] == pytest.approx(3e-4) and "reward.reward_offload" in demo["hparams"]
    assert demo["status"] == ext["status"] == "STATUS_SUCCESS"
    import json

    final = json.loads((runs / "runs" / "demo" / "result.json").read_text())["final_eval"]
    assert _metric(demo, "final_eval/completion_rate") == pytest.approx(final["completion_rate"], rel=1e-5)
    assert _metric(demo, "final_eval/battery_usage") == pytest.approx(final["battery_usage"], rel=1e-5)
    metrics = {m["name"]["tag"] for m in run_board.experiment()["metricInfos"]}
    assert {"final_eval/completion_rate", "final_eval/battery_usage", "eval/completion_rate"} <= metrics


def test_a_resumed_session_writes_no_second_start_and_a_run_without_tensorboard_writes_no_events(runs):
    tags = _tags(runs / "runs" / "extended")
    assert tags.count("_hparams_/session_start_info") == 1 and tags.count("_hparams_/experiment") == 1
    assert tags.count("custom_scalars__config__") == 1
    assert not list((runs / "quiet").rglob("*tfevents*"))


# ---- a tuning study ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """``single``: 3 trials of hpo/tune_reward.py (its objective replaced by a fast stand-in), resumed to 4;
    ``states``: a study with a complete, a pruned and a failed trial; ``mo``: a multi-objective study;
    ``quiet``: --no-tensorboard."""
    root = tmp_path_factory.mktemp("hpo")
    import tuning_fakes  # hpo/tune_reward.py's main in this process, its objective a fast stand-in

    assert tuning_fakes.main(["--quick", "--trials", "3", "--out", str(root / "single")]) == 0
    assert tuning_fakes.main(["--quick", "--trials", "4", "--out", str(root / "single")]) == 0  # a rerun continues it
    assert tuning_fakes.main(["--quick", "--trials", "2", "--out", str(root / "quiet"), "--no-tensorboard"]) == 0
    dist = {"reward_offload": FloatDistribution(0.0, 20.0)}
    states = optuna.create_study(direction="maximize")
    states.add_trial(create_trial(params={"reward_offload": 8.0}, distributions=dist, value=120.0,
                                  intermediate_values={0: 60.0, 1: 110.0},
                                  user_attrs={"per_seed": [{"completion_rate": 70.0, "battery_usage": 50.0},
                                                           {"completion_rate": 80.0, "battery_usage": 50.0}]}))
    states.add_trial(create_trial(params={"reward_offload": 2.0}, distributions=dist, state=TrialState.PRUNED,
                                  intermediate_values={0: -40.0}))
    states.add_trial(create_trial(params={"reward_offload": 19.0}, distributions=dist, state=TrialState.FAIL,
                                  user_attrs={"error": "RuntimeError: boom"}))
    write_study_board(states, root / "states", ["episode_reward_mean"])
    mo = optuna.create_study(directions=["maximize", "minimize"])
    for x in (3.0, 9.0):
        mo.add_trial(create_trial(params={"reward_offload": x}, distributions=dist, values=[60 + x, 40 + x]))
    write_study_board(mo, root / "mo", ["completion_rate", "battery_usage"])
    return root


@pytest.mark.parametrize("name, n", [("single", 4), ("states", 3), ("mo", 2)])
def test_a_study_has_one_hparams_session_per_trial(studies, name, n):
    with TensorBoard(studies / name) as tb:
        groups = tb.wait_for(lambda t: len(t.session_groups()) >= n and t.session_groups())
        plugins = tb.plugins()
        sessions = _by_run(groups)
        assert sorted(sessions) == [f"tensorboard/trial_{i:04d}" for i in range(n)]
        assert plugins["hparams"]["enabled"] and plugins["scalars"]["enabled"]
        if name == "single":  # the sampled parameters and the objective of each trial
            for s in sessions.values():
                assert {"state", "trial", "reward_offload", "actor_lr"} <= set(s["hparams"])
                assert s["hparams"]["state"] == "COMPLETE" and s["status"] == "STATUS_SUCCESS"
                assert _metric(s, "objective/episode_reward_mean") is not None
        if name == "states":
            st = {s["hparams"]["state"]: s for s in sessions.values()}
            assert st["COMPLETE"]["status"] == "STATUS_SUCCESS" and st["FAIL"]["status"] == "STATUS_FAILURE"
            assert st["PRUNED"]["status"] == "STATUS_UNKNOWN"  # a pruned trial shows as PRUNED in its state
            assert st["COMPLETE"]["hparams"]["reward_offload"] == 8.0
            assert _metric(st["COMPLETE"], "trial/completion_per_battery") == pytest.approx(75.0 / 50.0)
            assert _metric(st["PRUNED"], "objective/intermediate") == -40.0
            assert _metric(st["PRUNED"], "objective/episode_reward_mean") is None
            curve = tb.get("data/plugin/scalars/scalars?run=tensorboard/trial_0000&tag=objective/intermediate")
            assert [(p[1], p[2]) for p in curve] == [(0, 60.0), (1, 110.0)]
        if name == "mo":
            for s in sessions.values():
                x = s["hparams"]["reward_offload"]
                assert _metric(s, "objective/completion_rate") == 60 + x
                assert _metric(s, "objective/battery_usage") == 40 + x


def test_a_study_board_is_rebuilt_the_same_and_no_tensorboard_writes_none(studies, tmp_path):
    board = studies / "single" / "tensorboard"
    before = {p.relative_to(board): p.read_bytes() for p in board.rglob("*tfevents*")}
    study = optuna.load_study(study_name=optuna.get_all_study_names(f"sqlite:///{studies / 'single' / 'study.db'}")[0],
                              storage=f"sqlite:///{studies / 'single' / 'study.db'}")
    summary = [e for e in EventFileLoader(str(board / "study" / "events.out.tfevents.fv_sb3")).Load()
               for v in e.summary.value if v.tag.startswith("study summary")]
    text = summary[0].summary.value[0].tensor.string_val[0].decode() if summary else ""
    write_study_board(study, studies / "single", ["episode_reward_mean"], text)
    assert {p.relative_to(board): p.read_bytes() for p in board.rglob("*tfevents*")} == before
    assert not (studies / "quiet" / "tensorboard").exists()
    assert not list((studies / "quiet").rglob("*tfevents*"))


# ---- the ablation grid ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("abl") / "ablation"
    _py("experiments/ablation.py", "--quick", "--methods", "mappo,onboard", "--generalization", "none",
        "--no-figures", "--no-progress", "--out", str(out), timeout=600)
    return out


def _board_bytes(board: Path) -> dict[Path, bytes]:
    return {p.relative_to(board): p.read_bytes() for p in sorted(board.rglob("*tfevents*"))}


def test_the_grid_board_has_a_margin_chart_per_kpi_with_every_method_and_heuristic(grid):
    with TensorBoard(grid) as tb:
        layout = tb.wait_for(lambda t: t.layout())
        plugins = tb.plugins()
        assert plugins["custom_scalars"]["enabled"] and plugins["scalars"]["enabled"] and plugins["text"]["enabled"]
        [cat] = [c for c in layout["category"] if c["title"].startswith("grid network_aware")]
        charts = {c["title"]: c["margin"]["series"][0] for c in cat["chart"]}
        assert charts["completion % (grid)"] == {"value": "held-out/completion_rate", "lower": "held-out/completion_rate/low",
                                                 "upper": "held-out/completion_rate/high"}
        assert {"battery usage % (grid)", "team episode reward (grid)"} <= set(charts) and len(charts) == len(GRID_KPIS)
        board = "network_aware/tensorboard/"
        tags = tb.get("data/plugin/scalars/tags")
        assert {f"{board}{r}" for r in ("mappo", "heuristic_onboard")} <= set(tags)
        assert "held-out/completion_rate/high" in tags[f"{board}mappo"]
        assert f"{board}table3" in tb.get("data/plugin/text/tags")

        def series(run, tag):
            return [(p[1], p[2]) for p in tb.get(f"data/plugin/scalars/scalars?run={board}{run}&tag={tag}")]

        # the mean over both seeds' eval.csv, inside its interval; the heuristic flat at its Table III value
        import csv

        rows = [list(csv.DictReader((grid / "network_aware" / "runs" / f"mappo_s{s}" / "train" / "eval.csv").open()))
                for s in (0, 1)]
        steps = [int(r["env_steps"]) for r in rows[0]]
        mean = series("mappo", "held-out/completion_rate")
        assert [s for s, _ in mean] == steps
        for (_s, m), lo, hi, r0, r1 in zip(mean, series("mappo", "held-out/completion_rate/low"),
                                          series("mappo", "held-out/completion_rate/high"), rows[0], rows[1], strict=True):
            assert m == pytest.approx((float(r0["completion_rate"]) + float(r1["completion_rate"])) / 2, rel=1e-5)
            assert lo[1] <= m <= hi[1]
        t3 = list(csv.DictReader((grid / "network_aware" / "table3.csv").open()))
        onboard = next(r for r in t3 if r.get("method") == "onboard" or "onboard" in str(r.values()))
        flat = series("heuristic_onboard", "held-out/completion_rate")
        assert [s for s, _ in flat] == [steps[0], steps[-1]] and flat[0][1] == flat[1][1]
        assert any(math.isclose(flat[0][1], float(v), rel_tol=1e-3) for v in onboard.values()
                   if v.replace(".", "", 1).replace("-", "", 1).isdigit())


def test_report_only_rebuilds_the_grid_board_byte_for_byte(grid):
    board = grid / "network_aware" / "tensorboard"
    before = _board_bytes(board)
    assert before
    import shutil

    shutil.rmtree(board)
    _py("experiments/ablation.py", "--report-only", "--quick", "--methods", "mappo,onboard", "--generalization",
        "none", "--no-figures", "--out", str(grid))
    assert _board_bytes(board) == before


def test_the_screenshot_script_names_a_missing_chromium_in_one_line():
    p = preloaded.run([sys.executable, "scripts/screenshots.py", "--chromium", "no-such-chromium"], cwd=ROOT,
                       timeout=120)
    assert p.returncode == 2 and "no-such-chromium" in p.stderr and "apt-get install -y chromium" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs Chromium (apt-get install -y chromium)")
def test_the_screenshot_script_draws_the_three_dashboards(tmp_path):
    p = subprocess.run([sys.executable, "scripts/screenshots.py", "--out", str(tmp_path), "--env-steps", "2048"],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    for name in ("run", "study", "grid"):
        assert (tmp_path / f"tensorboard_{name}.png").stat().st_size > 10_000

"""The ablation grid: layout, skip of finished jobs, resume of interrupted ones, corrupt results, the progress
bar, option validation, and a subprocess smoke test of ``experiments/ablation.py --quick`` (training,
heuristics, stats, tables, figures)."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import logging
import sys
from pathlib import Path

import preloaded
import pytest
import yaml

from fv_sb3.cli import settings_from
from fv_sb3.commands import ablation as cmd
from fv_sb3.env import list_presets
from fv_sb3.evaluation.heuristics import HEURISTICS
from fv_sb3.io import atomic_write_json
from fv_sb3.study import grid
from fv_sb3.study.grid import plan_grid, result_record, run_grid, run_job
from fv_sb3.study.jobs import LEARNED, VARIANTS, AblationSettings, Job, build_grid
from fv_sb3.study.results import is_finished, load_results
from fv_sb3.training.session import TrainConfig, resolve, resume, train

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "ablation.py"


def _script():
    spec = importlib.util.spec_from_file_location("ablation_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve the Args annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


def test_grid_layout_one_folder_per_job(tmp_path):
    jobs = build_grid(tmp_path, ["network_aware"], ["mappo", "ippo", "onboard"], [0, 1],
                      {"network_aware": ["easy", "paper_network_aware"]})
    kinds = [j.kind for j in jobs]
    assert kinds.count("heuristic") == 1 and kinds.count("train") == 4 and kinds.count("transfer") == 8
    assert kinds.index("heuristic") < kinds.index("train") < kinds.index("transfer")
    assert len({j.folder for j in jobs}) == len(jobs)
    train = {j.folder for j in jobs if j.kind == "train"}
    assert str(tmp_path / "network_aware" / "runs" / "mappo_s0") in train
    assert all(j.depends_on in train for j in jobs if j.kind == "transfer")


def _finish(job: Job, st: AblationSettings | None = None) -> None:
    """Write a result for ``job`` as run_job would, with one dummy episode."""
    kpis = {"episodes": 1, "seed": 0, "completion_rate": 50.0, "episode_reward_mean": 0.0,
            "per_episode": [{"completion_rate": 50.0, "episode_reward": 0.0}]}
    atomic_write_json(Path(job.folder) / "result.json", result_record(job, st or AblationSettings(), kpis))


def test_finished_jobs_are_skipped(tmp_path):
    jobs = build_grid(tmp_path, ["network_aware"], ["mappo", "onboard", "random"], [0, 1], {"network_aware": ["easy"]})
    done = [j for j in jobs if j.kind == "heuristic" and j.method == "onboard"] + [j for j in jobs if j.kind == "train" and j.seed == 0]
    for j in done:
        _finish(j)
    calls: list[str] = []

    def fake(job, st):
        calls.append(job.key)
        _finish(job)
        return {"status": "finished"}

    rep = run_grid(jobs, AblationSettings(), n_jobs=0, progress=False, runner=fake)
    assert sorted(rep.skipped) == sorted(j.key for j in done)
    assert sorted(calls) == sorted(j.key for j in jobs if j not in done)
    # the transfer of seed 1 ran after its train job
    assert calls.index(str(tmp_path / "network_aware" / "runs" / "mappo_s1")) < calls.index(
        str(tmp_path / "network_aware" / "generalization" / "mappo_s1__easy"))
    # a second pass runs nothing
    calls.clear()
    rep = run_grid(jobs, AblationSettings(), n_jobs=0, progress=False, runner=fake)
    assert calls == [] and len(rep.skipped) == len(jobs)


def test_transfer_of_a_failed_train_job_is_not_run(tmp_path):
    jobs = build_grid(tmp_path, ["network_aware"], ["mappo"], [0], {"network_aware": ["easy"]})
    rep = run_grid(jobs, AblationSettings(), n_jobs=0, progress=False, runner=lambda j, st: {"status": "failed"})
    assert set(rep.failed) == {j.key for j in jobs}
    assert not any(is_finished(j) for j in jobs)


def test_interrupted_training_writes_no_result(tmp_path, monkeypatch):
    monkeypatch.setattr(grid, "train", lambda cfg, **kw: {"status": "interrupted"})
    job = build_grid(tmp_path, ["network_aware"], ["mappo"], [0])[0]
    assert run_job(job, AblationSettings(env_steps=1024))["status"] == "interrupted"
    assert not is_finished(job)
    with pytest.raises(KeyboardInterrupt):  # the grid stops (Ctrl-C semantics), finished results stay
        run_grid([job], AblationSettings(), n_jobs=0, progress=False, runner=lambda j, st: {"status": "interrupted"})


def test_interrupted_job_with_checkpoint_goes_through_resume(tmp_path, monkeypatch):
    st = AblationSettings(env_steps=1024, episodes=2, eval_freq=0, checkpoint_freq=512, n_envs=2)
    job = build_grid(tmp_path, ["network_aware"], ["mappo"], [0])[0]
    run_dir = Path(job.folder) / "train"
    # a run interrupted after its first checkpoint: checkpoints exist, no final model, no result
    train(TrainConfig(method="mappo", env_steps=768, seed=0, run_dir=str(run_dir), n_envs=2, eval_freq=0,
                      final_eval=False, checkpoint_freq=512, progress_bar=False, tensorboard=False))
    (run_dir / "final_model.zip").unlink()
    (run_dir / "result.json").unlink()
    assert grid.has_checkpoint(run_dir)
    calls = {"resume": 0, "train": 0}
    real_resume, real_train = resume, train

    def spy_resume(*a, **kw):
        calls["resume"] += 1
        return real_resume(*a, env_steps=1024, **kw)

    def spy_train(*a, **kw):
        calls["train"] += 1
        return real_train(*a, **kw)

    monkeypatch.setattr(grid, "resume", spy_resume)
    monkeypatch.setattr(grid, "train", spy_train)
    res = run_job(job, st)
    assert calls == {"resume": 1, "train": 0}
    assert res["status"] == "finished" and res["train"]["how"] == "resumed"
    assert res["train"]["env_steps"] >= 1024
    assert is_finished(job) and len(res["per_episode"]) == 2
    saved = json.loads((Path(job.folder) / "result.json").read_text())
    assert saved["kpis"]["episodes"] == 2 and saved["job"]["method"] == "mappo"


def test_the_progress_bar_counts_skipped_and_failed_jobs_and_ends_at_100(tmp_path, capsys):
    jobs = build_grid(tmp_path, ["network_aware"], ["mappo", "onboard", "random"], [0], {"network_aware": ["easy"]})
    _finish(next(j for j in jobs if j.method == "onboard"))

    def fake(job, st):  # the train job fails, so its transfer is never run
        if job.method == "random":
            _finish(job)
            return {"status": "finished"}
        return {"status": "failed"}

    rep = run_grid(jobs, AblationSettings(), n_jobs=0, progress=True, runner=fake)
    assert len(rep.skipped) == 1 and len(rep.finished) == 1 and len(rep.failed) == 2
    err = capsys.readouterr().err
    assert "100%" in err and f"{len(jobs)}/{len(jobs)}" in err.replace(" ", "")


def _corrupt(path: Path, how: str) -> None:
    if how == "not-json":
        path.write_text("this is not JSON")
    elif how == "truncated":
        path.write_text(path.read_text()[:40])
    else:  # a key a result holds is missing
        data = json.loads(path.read_text())
        del data["per_episode"]
        path.write_text(json.dumps(data))


@pytest.mark.parametrize("how", ["not-json", "truncated", "missing-keys"])
def test_a_corrupt_result_is_named_and_its_job_redone(how, tmp_path, caplog):
    jobs = build_grid(tmp_path, ["network_aware"], ["onboard", "random"], [0])
    for j in jobs:
        _finish(j)
    bad = Path(jobs[0].folder) / "result.json"
    _corrupt(bad, how)
    with caplog.at_level(logging.WARNING, logger="fv_sb3.study.results"):
        res = load_results(tmp_path, "network_aware", jobs)
    assert list(res["heuristic"]) == ["random"] and str(bad) in caplog.text
    plan = plan_grid(jobs, AblationSettings())
    assert list(plan.corrupt) == [jobs[0].key] and str(bad) in plan.corrupt[jobs[0].key]
    calls: list[str] = []

    def fake(job, st):
        calls.append(job.key)
        _finish(job)
        return {"status": "finished"}

    rep = run_grid(jobs, AblationSettings(), n_jobs=0, progress=False, runner=fake, plan=plan)
    assert calls == [jobs[0].key] and rep.redone == [jobs[0].key]
    assert is_finished(jobs[0])


def test_results_of_other_settings_are_refused_or_overwritten(tmp_path):
    st = AblationSettings(env_steps=2048, episodes=3)
    jobs = build_grid(tmp_path, ["network_aware"], ["mappo", "onboard"], [0], {"network_aware": ["easy"]})
    for j in jobs:
        _finish(j, st)
    assert not plan_grid(jobs, st).todo
    asked = AblationSettings(env_steps=8192, episodes=3, heuristic_episodes=30)
    plan = plan_grid(jobs, asked)
    train, transfer = jobs[1].key, jobs[2].key
    assert set(plan.mismatched) == {train, transfer}  # the heuristic's protocol did not change
    assert plan.mismatched[train] == [("env_steps", 2048, 8192)]
    with pytest.raises(grid.SettingsMismatch, match="env_steps 2048 \\(recorded\\) vs 8192 \\(asked\\)"):
        run_grid(jobs, asked, n_jobs=0, progress=False, runner=lambda j, s: {"status": "finished"})
    calls: list[str] = []

    def fake(job, s):
        assert not Path(job.folder).exists()  # overwritten: the old folder is cleared first
        calls.append(job.key)
        _finish(job, s)
        return {"status": "finished"}

    rep = run_grid(jobs, asked, n_jobs=0, progress=False, runner=fake, plan=plan_grid(jobs, asked, overwrite=True))
    assert calls == [train, transfer] and rep.skipped == [jobs[0].key]
    assert not plan_grid(jobs, asked).todo


def test_an_unfinished_train_run_of_other_settings_is_a_mismatch(tmp_path):
    st = AblationSettings(env_steps=1024, eval_freq=0, checkpoint_freq=512, n_envs=2)
    job = build_grid(tmp_path, ["network_aware"], ["mappo"], [0])[0]
    (Path(job.folder) / "train").mkdir(parents=True)
    cfg = TrainConfig(method="mappo", env_steps=4096, seed=0, n_envs=2, eval_freq=0, checkpoint_freq=512,
                               run_dir=str(Path(job.folder) / "train"))
    cfg, hp = resolve(cfg)
    (Path(job.folder) / "train" / "config.yml").write_text(yaml.safe_dump(
        {"train": dataclasses.asdict(cfg), "hyperparams": dataclasses.asdict(hp)}))
    assert plan_grid([job], st).mismatched == {job.key: [("env_steps", 4096, 1024)]}
    assert not plan_grid([job], AblationSettings(env_steps=4096, eval_freq=0, checkpoint_freq=512, n_envs=2)).mismatched


def test_the_committed_record_derives_the_default_settings():
    """The committed results, whether they record their settings or predate that (the variants, the repaired model),
    match the default grid."""
    out = ROOT / "reports"
    others = [p for p in list_presets(network_models=False) if p != "network_aware"]
    jobs = build_grid(out, ["network_aware"], [*LEARNED, *HEURISTICS], range(5), {"network_aware": others})
    jobs += build_grid(out / "variants", ["network_aware"], list(VARIANTS), range(5), {"network_aware": others})
    jobs += build_grid(out, ["paper_network_aware"], [*LEARNED, *HEURISTICS], range(5))
    plan = plan_grid(jobs, AblationSettings())
    assert not plan.mismatched and not plan.corrupt and not plan.todo
    assert len(plan.skip) == len(jobs) == len(plan.other_code)  # usable, and reported as another code version
    changed = plan_grid(jobs[:20], AblationSettings(episodes=5, fast=False))
    assert {k for d in changed.mismatched.values() for k, _, _ in d} == {"episodes", "fast"}
    # a 20k-step grid never takes the 200k run for its own
    mappo = build_grid(out, ["network_aware"], ["mappo"], [0])
    assert plan_grid(mappo, AblationSettings(env_steps=20_000)).mismatched == {
        mappo[0].key: [("env_steps", 200_000, 20_000)]}


def test_no_fast_reaches_every_training_job(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(grid, "train", lambda cfg, **kw: seen.append(cfg.fast) or {"status": "interrupted"})
    args = cmd.parse_args(["--no-fast", "--methods", "mappo"])
    st = settings_from(AblationSettings, args)
    assert args.fast is False and st.fast is False and cmd.parse_args([]).fast is True
    job = build_grid(tmp_path, ["network_aware"], ["mappo"], [0])[0]
    run_job(job, st)
    assert seen == [False]
    assert grid.job_settings(job, st)["fast"] is False


@pytest.mark.parametrize("key", sorted(cmd.QUICK))
def test_an_explicit_option_wins_over_quick(key):
    """Every option --quick presets, given explicitly (even with its default value), is kept."""
    mod = cmd
    default = getattr(mod.Args(), key)
    given = default if default is not None else 200_000  # env_steps: None means the YAML's, 200000
    values = [str(v) for v in given] if isinstance(given, list) else [str(given)]
    args = mod.parse_args(["--quick", f"--{key.replace('_', '-')}", *values])
    assert getattr(args, key) == given != mod.QUICK[key]
    others = {k: v for k, v in mod.QUICK.items() if k != key}
    assert all(getattr(args, k) == v for k, v in others.items())


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--methods", "mappo,foo"], "--methods 'foo'"),
        (["--scenario", "nowhere"], "--scenario 'nowhere'"),
        (["--seeds", "4-1"], "--seeds '4-1'"),
        (["--seeds", "a"], "--seeds 'a'"),
        (["--jobs", "-1"], "--jobs -1"),
        (["--episodes", "0"], "--episodes 0"),
        (["--hyperparams", "/no/such.yaml"], "--hyperparams '/no/such.yaml'"),
        (["--generalization", "moon"], "--generalization 'moon'"),
        (["--compare-to", "/no/such/record"], "--compare-to '/no/such/record'"),
        (["--policy", "nowhere:Policy"], "--policy 'nowhere:Policy': module 'nowhere' not found"),
        (["--policy", "user_policies:Mmde"], "its name 'mmde' is already a row"),
        (["--hyperparams", "{t}/list.yml"], "--hyperparams '{t}/list.yml' for method mappo on network_aware: "),
        (["--hyperparams", "{t}/key.yml"], "unknown hyperparameter 'ent_coeff'"),
        (["--out", "{t}/a_file"], "--out '{t}/a_file' is a file, not a folder"),
    ],
)
def test_bad_options_are_refused_before_any_work(argv, message, tmp_path, capsys):
    (tmp_path / "list.yml").write_text("- 1\n- 2\n")
    (tmp_path / "key.yml").write_text("default:\n  ent_coeff: 0.1\n")
    (tmp_path / "a_file").write_text("x")
    argv = [a.format(t=tmp_path) for a in argv]
    mod = _script()
    with pytest.raises(SystemExit) as exc:
        mod.main(["--methods", "mappo", *argv] + ([] if "--out" in argv else ["--out", str(tmp_path / "o")]))
    assert exc.value.code == 2
    out, err = capsys.readouterr()
    assert message.format(t=tmp_path) in err and out == ""
    assert len(err.strip().splitlines()) == 3  # usage, the message, the pointer to --help
    assert not (tmp_path / "o").exists()


def test_method_groups_and_seed_ranges():
    mod = cmd
    assert mod.parse_methods("default")[0][:3] == ["mappo", "ippo", "cppo"]
    assert "mappo_lstm" in mod.parse_methods("all")[0] and "mappo_lstm" not in mod.parse_methods("default")[0]
    assert mod.parse_methods("mappo,learned") == (["mappo", "ippo", "cppo"], {})
    assert mod.parse_seeds("0-2,7,1") == [0, 1, 2, 7]


def test_quick_smoke_subprocess(tmp_path):
    out = tmp_path / "reports"
    cmd = [sys.executable, str(SCRIPT), "--quick", "--out", str(out), "--jobs", "2", "--no-progress"]
    p = preloaded.run(cmd, cwd=ROOT, timeout=240)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    root = out / "network_aware"
    for name in ("table3.md", "table3.csv", "stats.md", "stats.csv", "generalization.md", "generalization.csv",
                 "fig4_learning_curves.png", "fig3_network.png", "ablation_log.jsonl"):
        assert (root / name).is_file() and (root / name).stat().st_size > 0, name
    with (root / "table3.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == ["onboard", "random", "mmde", "ippo", "mappo"]  # Table III order
    assert "heuristic, reference" in (root / "generalization.md").read_text()
    assert {"completion_rate", "episode_reward_mean", "true_median_latency", "decision_actions.local"} <= set(rows[0])
    assert float(rows[0]["episode_reward_mean"]) == pytest.approx(-6693.21, abs=0.01)
    assert "(83.3)" in (root / "table3.md").read_text()
    assert "In short" in (root / "stats.md").read_text()
    assert (root / "runs" / "mappo_s1" / "train" / "eval.csv").is_file()
    # a rerun skips every finished job
    p = preloaded.run(cmd, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "0 ran, 12 skipped (finished before)" in p.stdout


@pytest.mark.parametrize("argv, out", [
    ([], "runs/ablation"),
    (["--quick"], "runs/ablation-quick"),
    (["--quick", "--env-steps", "8192"], "runs/ablation-quick-8192steps"),
    (["--env-steps", "2048", "--episodes", "3"], "runs/ablation-2048steps-3ep"),
    (["--no-fast"], "runs/ablation-sb3loops"),
    (["--seeds", "0", "--methods", "mappo"], "runs/ablation"),  # the same budget: the same folder
    (["--quick", "--out", "x"], "x"),
])
def test_a_grid_of_another_budget_gets_its_own_default_folder(argv, out, monkeypatch):
    monkeypatch.setenv("FV_SB3_TINY", "1")  # the tiny budgets keep the folder the command names
    assert cmd.parse_args(argv).out == out

"""The ablation grid: layout, skip of finished jobs, resume of interrupted ones, option validation, and a
subprocess smoke test of ``experiments/ablation.py --quick`` (training, heuristics, stats, tables, figures)."""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fv_sb3 import ablation
from fv_sb3.ablation import AblationSettings, Job, build_grid, is_finished, run_grid, run_job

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


def _finish(job: Job) -> None:
    ablation.atomic_write_json(Path(job.folder) / "result.json", {"status": "finished", "job": {}})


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
    import fv_sb3.train as tr

    monkeypatch.setattr(tr, "train", lambda cfg, **kw: {"status": "interrupted"})
    job = build_grid(tmp_path, ["network_aware"], ["mappo"], [0])[0]
    assert run_job(job, AblationSettings(env_steps=1024))["status"] == "interrupted"
    assert not is_finished(job)
    with pytest.raises(KeyboardInterrupt):  # the grid stops (Ctrl-C semantics), finished results stay
        run_grid([job], AblationSettings(), n_jobs=0, progress=False, runner=lambda j, st: {"status": "interrupted"})


def test_interrupted_job_with_checkpoint_goes_through_resume(tmp_path, monkeypatch):
    import fv_sb3.train as tr

    st = AblationSettings(env_steps=1024, episodes=2, eval_freq=0, checkpoint_freq=512, n_envs=2)
    job = build_grid(tmp_path, ["network_aware"], ["mappo"], [0])[0]
    run_dir = Path(job.folder) / "train"
    # a run interrupted after its first checkpoint: checkpoints exist, no final model, no result
    tr.train(tr.TrainConfig(method="mappo", env_steps=768, seed=0, run_dir=str(run_dir), n_envs=2, eval_freq=0,
                            final_eval=False, checkpoint_freq=512, progress_bar=False, tensorboard=False))
    (run_dir / "final_model.zip").unlink()
    (run_dir / "result.json").unlink()
    assert ablation.has_checkpoint(run_dir)
    calls = {"resume": 0, "train": 0}
    real_resume, real_train = tr.resume, tr.train

    def spy_resume(*a, **kw):
        calls["resume"] += 1
        return real_resume(*a, env_steps=1024, **kw)

    def spy_train(*a, **kw):
        calls["train"] += 1
        return real_train(*a, **kw)

    monkeypatch.setattr(tr, "resume", spy_resume)
    res = run_job(job, st)
    monkeypatch.setattr(tr, "train", spy_train)
    assert calls["resume"] == 1
    assert res["status"] == "finished" and res["train"]["how"] == "resumed"
    assert res["train"]["env_steps"] >= 1024
    assert is_finished(job) and len(res["per_episode"]) == 2
    saved = json.loads((Path(job.folder) / "result.json").read_text())
    assert saved["kpis"]["episodes"] == 2 and saved["job"]["method"] == "mappo"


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
    ],
)
def test_bad_options_are_refused_before_any_work(argv, message, tmp_path, capsys):
    mod = _script()
    with pytest.raises(SystemExit) as exc:
        mod.main([*argv, "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "allowed" in err
    assert not (tmp_path / "o").exists()


def test_method_groups_and_seed_ranges():
    mod = _script()
    assert mod.expand_methods("default")[:3] == ["mappo", "ippo", "cppo"]
    assert "mappo_lstm" in mod.expand_methods("all") and "mappo_lstm" not in mod.expand_methods("default")
    assert mod.expand_methods("mappo,learned") == ["mappo", "ippo", "cppo"]
    assert mod.parse_seeds("0-2,7,1") == [0, 1, 2, 7]


def test_quick_smoke_subprocess(tmp_path):
    out = tmp_path / "reports"
    cmd = [sys.executable, str(SCRIPT), "--quick", "--out", str(out), "--jobs", "2", "--no-progress"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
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
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "0 ran, 12 skipped" in p.stdout

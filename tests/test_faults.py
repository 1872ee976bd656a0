"""Faults: kill -9 at chosen points (``$FV_SB3_KILL_AT``), concurrent processes, corrupt files, bad inputs.

Each case leaves a usable state: a second owner of a folder is refused in one line, a killed grid leaves no
worker behind, a run killed after its last update resumes to the finished run, two tuning processes never
draw the same trial, a corrupt curve file is named and left out.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import optuna
import preloaded
import pytest

from fv_sb3.analysis.figures import learning_curves
from fv_sb3.lifecycle import FAULT_ENV
from fv_sb3.training.locks import FolderInUse, folder_lock
from fv_sb3.training.ownership import check_new_run
from fv_sb3.training.run_folder import RunFileError, append_command, read_eval_csv
from fv_sb3.training.session import TrainConfig, plan_resume, resume, train
from fv_sb3.tuning.study import SurplusTrial, _Owned, make_sampler, trial_seed

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _env(**extra: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop(FAULT_ENV, None)
    env.update(extra)
    return env


def _holder(folder: Path) -> subprocess.Popen:
    """A process that holds ``folder``'s lock until killed (it prints 'held' once it does)."""
    code = (f"import time; from fv_sb3.training.locks import folder_lock\nwith folder_lock({str(folder)!r}):\n"
            "    print('held', flush=True); time.sleep(60)")
    p = subprocess.Popen([PY, "-c", code], env=_env(), stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


# ---- one owner per folder ------------------------------------------------------------------------


def test_a_second_process_on_a_run_folder_is_refused_naming_the_holder(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    holder = _holder(run_dir)
    try:
        with pytest.raises(FolderInUse) as e:
            train(TrainConfig(env_steps=64, run_dir=str(run_dir), eval_freq=0, final_eval=False, progress_bar=False))
        msg = str(e.value)
        assert f"pid {holder.pid}" in msg and "python" in msg and "\n" not in msg, msg
        assert not (run_dir / "config.yml").exists()  # refused before any work
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path):
    holder = _holder(tmp_path)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    with folder_lock(tmp_path, "run folder", command="next"):
        assert (tmp_path / ".lock").read_text().split() == [str(os.getpid()), "next"]


def test_train_cli_second_process_is_one_line_exit_2(tmp_path):
    (tmp_path / "r").mkdir()
    holder = _holder(tmp_path / "r")
    try:
        out = subprocess.run([PY, "experiments/train.py", "--env-steps", "64", "--run-dir", str(tmp_path / "r")],
                             cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    finally:
        holder.kill()
        holder.wait()
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"is in use by pid {holder.pid}" in out.stderr


@pytest.mark.parametrize("leftover", ["config.yml", "result.json", "final_model.zip", "progress.csv",
                                      "events.out.tfevents.1.host.1.0"])
def test_a_folder_holding_another_run_is_refused_unless_overwritten(tmp_path, leftover):
    (tmp_path / leftover).write_text("x")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=f"already holds a run \\({leftover}\\).*--resume.*--overwrite"):
        check_new_run(tmp_path)
    res = train(TrainConfig(env_steps=64, run_dir=str(tmp_path), eval_freq=0, final_eval=False, progress_bar=False,
                            n_envs=1, tensorboard=False), overwrite=True)
    assert res["status"] == "finished"
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only run files are cleared
    assert leftover in ("config.yml", "result.json", "final_model.zip", "progress.csv") or not (tmp_path / leftover).exists()


def _train_main(capsys, *argv: str) -> tuple[int, str]:
    """experiments/train.py's exit code and stderr, run in this process."""
    key = "experiments_train"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, ROOT / "experiments" / "train.py")
        sys.modules[key] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[key])
    try:
        code = sys.modules[key].main(list(argv))
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def test_train_cli_overwrite_clears_a_folder_holding_another_run(tmp_path, capsys):
    run_dir = tmp_path / "mappo_s0"
    argv = ["--method", "mappo", "--seed", "0", "--env-steps", "64", "--n-envs", "1", "--eval-freq", "0",
            "--no-progress-bar", "--run-dir", str(run_dir)]
    assert _train_main(capsys, *argv) == (0, "")
    code, err = _train_main(capsys, *argv)
    assert code == 2 and "already holds a run" in err and "--overwrite" in err, err
    assert _train_main(capsys, *argv, "--overwrite") == (0, "")
    assert len((run_dir / "command.txt").read_text().splitlines()) == 1  # the new run's session alone
    assert json.loads((run_dir / "result.json").read_text())["status"] == "finished"


# ---- the final save and the result, one step ----------------------------------------------------


def _tiny_cli(run_dir: Path) -> list[str]:
    # 1000 env steps with rollouts of 2 envs x 128 steps: SB3 trains 1024 (4 rollouts)
    return [PY, "experiments/train.py", "--env-steps", "1000", "--n-envs", "2", "--checkpoint-freq", "512",
            "--eval-freq", "512", "--eval-episodes", "1", "--no-progress-bar", "--run-dir", str(run_dir)]


@pytest.mark.parametrize("point", ["train_end", "final_eval_done", "final_model_saved"])
def test_a_run_killed_after_its_last_update_resumes_to_the_finished_run(tmp_path, point):
    run_dir = tmp_path / "run dir"
    killed = subprocess.run(_tiny_cli(run_dir), cwd=ROOT, env=_env(**{FAULT_ENV: point}), capture_output=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL
    assert not (run_dir / "result.json").exists()
    plan_resume(run_dir, env_steps=1000)  # the budget asked, below the 1024 trained: accepted
    res = resume(run_dir, progress_bar=False)
    saved = json.loads((run_dir / "result.json").read_text())
    assert saved["status"] == "finished" and saved["env_steps"] == 1024 and res["env_steps"] == 1024
    assert "final_eval" in saved
    assert resume(run_dir)["resumed"] is False  # finished: nothing more to do
    first = (run_dir / "command.txt").read_text().splitlines()[0]
    assert shlex.split(first)[-1] == str(run_dir)  # the line pastes back: the path with a space is quoted


# ---- workers die with the grid -------------------------------------------------------------------


def _session_pids(sid: int) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if os.getsid(int(d.name)) == sid and "Z" not in (d / "stat").read_text().rsplit(")", 1)[1].split()[0]:
                    pids.append(int(d.name))
            except (OSError, ProcessLookupError):
                pass
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("moment", ["worker-start-up", "workers-running"])
def test_killing_the_grid_leaves_no_worker(tmp_path, moment):
    cmd = [PY, "experiments/ablation.py", "--methods", "mmde,random,onboard,cloud", "--seeds", "0", "--jobs", "2",
           "--heuristic-episodes", "200", "--no-progress", "--no-figures", "--out", str(tmp_path / "grid"),
           "--compare-to", "none"]
    env = _env(**({FAULT_ENV: "grid_submitted"} if moment == "worker-start-up" else {}))
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    if moment == "workers-running":  # the parent dies once its workers run their jobs
        end = time.time() + 120
        while time.time() < end and len(_session_pids(p.pid)) < 3:
            time.sleep(0.1)
        assert len(_session_pids(p.pid)) >= 3, "the workers did not start"
        time.sleep(0.5)
        p.send_signal(signal.SIGKILL)
    assert p.wait(timeout=120) == -signal.SIGKILL
    # a worker is guarded from the start of its start-up (fv_sb3.lifecycle), before any heavy import
    end = time.time() + 5
    while time.time() < end and _session_pids(p.pid):
        time.sleep(0.1)
    left = _session_pids(p.pid)
    for pid in left:  # clean up before failing
        os.kill(pid, signal.SIGKILL)
    assert not left, f"orphan workers {left}"
    assert not list((tmp_path / "grid").rglob("result.json")) or moment == "workers-running"


MAIN_SCRIPT = """
import concurrent.futures as cf, multiprocessing as mp, os, sys
with open(sys.argv[1], "a") as f:
    f.write(__name__ + "\\n")  # each import of this script as a main module leaves its name
from fv_sb3.lifecycle import exit_with_parent, light_spawn_main
if __name__ == "__main__":
    with light_spawn_main() if sys.argv[2] == "light" else open(os.devnull):
        with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=exit_with_parent,
                                    initargs=(os.getpid(),)) as ex:
            assert ex.submit(os.getpid).result() != os.getpid()
"""


@pytest.mark.parametrize("how, imports", [("light", ["__main__"]), ("plain", ["__main__", "__mp_main__"])])
def test_spawned_workers_start_without_importing_the_parent_script(tmp_path, how, imports):
    (tmp_path / "script.py").write_text(MAIN_SCRIPT)
    marker = tmp_path / "imports.txt"
    out = subprocess.run([PY, str(tmp_path / "script.py"), str(marker), how], env=_env(), capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert marker.read_text().split() == imports  # plain spawn re-imports the script: the control case


# ---- tuning: distinct trials, the target respected across processes ------------------------------


def test_two_processes_with_the_same_seed_draw_distinct_trials(tmp_path):
    storage = f"sqlite:///{tmp_path / 's.db'}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    studies = [optuna.create_study(storage=storage, study_name="s", load_if_exists=True,
                                   sampler=make_sampler(name, 0, 10)) for name in ("tpe", "tpe")]
    params = []
    for k in range(4):  # the two "processes" take turns, as two machines on one storage do
        trial = studies[k % 2].ask()
        params.append((trial.suggest_float("x", 0, 1), trial.suggest_int("n", 0, 10**6)))
        studies[k % 2].tell(trial, 0.0)
    assert len(set(params)) == 4
    seeds = [t.system_attrs["sampler_seed"] for t in studies[0].get_trials()]
    assert seeds == [trial_seed(0, n) for n in range(4)] and len(set(seeds)) == 4


def test_a_study_never_finishes_more_than_its_target(tmp_path):
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 's.db'}", study_name="s")
    owned = _Owned(lambda t: t.suggest_float("x", 0, 1), "a", target=2)
    running = study.ask()  # another process's trial, under way
    done = study.ask()
    study.tell(done, owned(done))  # this process: trial 1 finishes
    third = study.ask()
    with pytest.raises(SurplusTrial):
        owned(third)  # trials 0 (running elsewhere) and 1 reach the target: not run
    assert "surplus" in third.user_attrs or study.get_trials()[2].user_attrs.get("surplus")
    study.tell(running, 0.5)


TUNE = ["hpo/tune_reward.py", "--quick", "--trials", "2", "--env-steps", "128", "--seeds-per-trial", "1",
        "--n-evaluations", "1", "--eval-episodes", "1", "--n-envs", "1", "--no-tensorboard"]


@pytest.mark.slow  # two tuning processes: about 20 s of CPU, minutes on a loaded 2-core machine
def test_two_tuning_processes_on_one_out_run_distinct_trials_and_respect_the_target(tmp_path):
    out = tmp_path / "H"
    procs = [subprocess.Popen([PY, *TUNE, "--out", str(out)], cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    logs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], logs
    assert all("Traceback" not in log for log in logs), logs
    storage = f"sqlite:///{out / 'study.db'}"
    (name,) = optuna.get_all_study_names(storage)
    trials = optuna.load_study(study_name=name, storage=storage).get_trials()
    finished = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(finished) == 2  # the target, across both processes
    assert finished[0].params != finished[1].params
    for t in trials:  # anything else was refused before it ran: a surplus or a repeated defaults trial
        assert t in finished or {"surplus", "duplicate"} & set(t.user_attrs), (t.number, t.state, t.user_attrs)


def test_a_defaults_trial_enqueued_twice_runs_once(tmp_path):
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 's.db'}", study_name="s")
    for _ in range(2):  # two processes starting the study at the same moment each enqueue the defaults
        study.enqueue_trial({"x": 0.5})
    study.optimize(_Owned(lambda t: t.suggest_float("x", 0, 1), "a", target=2), n_trials=3, catch=(Exception,))
    trials = study.get_trials()
    done = [t.params["x"] for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 2 and done[0] == 0.5 and done[1] != 0.5
    assert "trial 0" in trials[1].user_attrs["duplicate"] and trials[1].state == optuna.trial.TrialState.FAIL


# ---- corrupt files the reports read --------------------------------------------------------------


GOOD_EVAL = "env_steps,episode_reward_mean,completion_rate\r\n512,-10.5,40.0\r\n1024,-8.0,45.0\r\n"


@pytest.mark.parametrize("content, words", [
    (GOOD_EVAL.encode()[:-12], "a row cut short"),
    (b"\xff\xfe\x00garbage\x80", "not UTF-8"),
    (b"", "empty"),
    (b"env_steps,episode_reward_mean,completion_rate\r\n", "no rows"),
    (b"env_steps,episode_reward_mean,completion_rate\r\n512,abc,1\r\n", "not a number"),
], ids=["truncated", "garbled", "empty", "header-only", "not-a-number"])
def test_a_corrupt_eval_csv_is_named_in_one_line_and_left_out_of_the_figures(tmp_path, caplog, content, words):
    path = tmp_path / "network_aware" / "runs" / "mappo_s0" / "train" / "eval.csv"
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    with pytest.raises(RunFileError) as e:
        read_eval_csv(path)
    assert str(path) in str(e.value) and words in str(e.value) and "\n" not in str(e.value)
    with caplog.at_level("WARNING"):
        assert learning_curves(tmp_path, "network_aware", "mappo") is None
    assert str(path) in caplog.text


def test_a_readable_eval_csv_reads_back(tmp_path):
    path = tmp_path / "eval.csv"
    path.write_text(GOOD_EVAL, newline="")
    assert [r["env_steps"] for r in read_eval_csv(path, ("completion_rate",))] == [512.0, 1024.0]


FAILED_ROW = "| MARL (FieldVision, MAPPO) `mappo` | FAILED ({seeds}) |" + " — |" * 8


@pytest.mark.parametrize("failed, rows, csv_rows", [
    ([("train", "mappo", 0)], [FAILED_ROW.format(seeds="s0")], [{"method": "mappo", "failed": "s0"}]),
    ([("train", "mappo", 0), ("train", "mappo", 2), ("heuristic", "mmde", None)],
     [FAILED_ROW.format(seeds="s0, s2"), "| Multi-Metric `mmde` | FAILED |" + " — |" * 8],
     [{"method": "mappo", "failed": "s0 s2"}, {"method": "mmde", "failed": "failed"}]),
], ids=["one-seed", "two-seeds-and-a-heuristic"])
def test_a_failed_job_marks_its_row_failed_in_table3(failed, rows, csv_rows):
    from fv_sb3.analysis.reports import table3
    from fv_sb3.study.jobs import Job

    res = {"heuristic": {}, "train": {}, "transfer": {}, "transfer_heuristic": {}}
    jobs = [Job(kind, m, "network_aware", "f", seed=seed) for kind, m, seed in failed]
    md, got = table3(res, "network_aware", failed=jobs)
    lines = md.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| Method |"))
    assert lines[header + 2:header + 2 + len(rows)] == rows  # right under the header, one row per method
    assert not lines[header + 2 + len(rows)].startswith("|")
    assert got == csv_rows


# ---- bad outputs and model files: one line, exit 2, before any work ------------------------------


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("model")
    train(TrainConfig(env_steps=64, n_envs=1, run_dir=str(run_dir), eval_freq=0, final_eval=False, progress_bar=False,
                      tensorboard=False, checkpoint_freq=0))
    return run_dir / "final_model.zip"


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder this process may not write in (root writes everywhere but in procfs)."""
    if os.geteuid() == 0:
        return Path("/proc/self")
    folder = tmp_path / "read-only"
    folder.mkdir(mode=0o500)
    return folder


@pytest.mark.parametrize("argv, named", [
    (["render", "--policy", "NOTZIP"], "notzip.zip"),
    (["render", "--out", "FILE/episode.gif"], "which is a file, not a folder"),
    (["render", "--out", "RO/episode.gif"], "not writable"),
    (["export", "MODEL", "--out", "RO/a.onnx"], "not writable"),
    (["export", "MODEL", "--out", "FILE/a.onnx"], "which is a file, not a folder"),
    (["export", "--runs", "TMP", "--out", "RO/actors"], "not writable"),
    (["evaluate", "--policy", "mmde", "--episodes", "1", "--json", "RO/kpis.json"], "not writable"),
    (["evaluate", "--policy", "mmde", "--episodes", "1", "--json", "FILE/kpis.json"], "which is a file, not a folder"),
    (["ablation", "--methods", "mmde", "--heuristic-episodes", "1", "--out", "TMP", "--no-progress"],
     "the report folder"),
], ids=["render-not-a-zip", "render-under-a-file", "render-read-only", "export-read-only", "export-under-a-file",
        "export-runs-read-only", "evaluate-json-read-only", "evaluate-json-under-a-file", "ablation-report-folder"])
def test_a_bad_output_or_model_file_is_one_line_exit_2_before_any_work(tmp_path, tiny_model, argv, named):
    (tmp_path / "FILE").write_text("a file")
    (tmp_path / "notzip.zip").write_text("not a zip")
    (tmp_path / "network_aware").write_text("a file where the ablation's report folder goes")
    names = {"NOTZIP": str(tmp_path / "notzip.zip"), "MODEL": str(tiny_model), "TMP": str(tmp_path)}
    args = [names.get(a, a.replace("FILE/", f"{tmp_path}/FILE/").replace("RO/", f"{_read_only_folder(tmp_path)}/"))
            for a in argv[1:]]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    out = preloaded.run([PY, f"experiments/{argv[0]}.py", *args], cwd=ROOT, env=_env(), timeout=300)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "Traceback" not in out.stderr and named in out.stderr, out.stderr
    error = [line for line in out.stderr.splitlines() if "error:" in line]
    assert len(error) == 1 and out.stdout == "", out.stdout + out.stderr  # no episode played, no job run
    assert "cannot be written" not in out.stderr  # refused by the check before the work, not by the write
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_render_into_a_missing_folder_makes_it(tmp_path):
    out = tmp_path / "new" / "sub" / "episode.gif"
    done = preloaded.run([PY, "experiments/render.py", "--policy", "mmde", "--set", "max_steps=3", "--out", str(out)],
                          cwd=ROOT, env=_env(), timeout=300)
    assert done.returncode == 0 and f"wrote {out}: 3 frames" in done.stdout, done.stdout + done.stderr
    assert out.read_bytes()[:6] == b"GIF89a"


INTERRUPTED_AT_EXIT = """
import atexit, os, runpy, signal, sys, time
def interrupt():  # registered first, run last: a Ctrl-C while the interpreter ends
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.5)
atexit.register(interrupt)
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


@pytest.mark.parametrize("argv", [
    ["experiments/train.py", "--env-steps", "64", "--n-envs", "1", "--eval-freq", "0", "--no-progress-bar",
     "--run-dir", "RUN"],
    ["experiments/evaluate.py", "--policy", "mmde", "--episodes", "1", "--set", "max_steps=3"],
], ids=["train", "evaluate"])
def test_a_ctrl_c_while_the_process_ends_is_ignored_quietly(tmp_path, argv):
    argv = [str(tmp_path / "run") if a == "RUN" else a for a in argv]
    out = subprocess.run([PY, "-c", INTERRUPTED_AT_EXIT, *argv], cwd=ROOT, env=_env(), capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "KeyboardInterrupt" not in out.stderr and "Exception ignored" not in out.stderr, out.stderr


# ---- command lines --------------------------------------------------------------------------------


def test_command_txt_quotes_each_argument(tmp_path):
    command = [PY, "experiments/train.py", "--run-dir", "my runs/a b", "--set", "name=it's"]
    append_command(tmp_path, command)
    assert shlex.split((tmp_path / "command.txt").read_text()) == command


def test_an_empty_env_config_is_refused_in_one_line(tmp_path):
    empty = tmp_path / "env.yml"
    empty.write_text("# nothing\n")
    out = preloaded.run([PY, "experiments/train.py", "--env-config", str(empty), "--run-dir", str(tmp_path / "r")],
                         cwd=ROOT, env=_env(), timeout=120)
    assert out.returncode == 2 and "holds no options" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("script", ["train", "evaluate"])
def test_an_unknown_env_option_names_the_script_s_own_help(script, tmp_path):
    args = ["--set", "no_such_option=1"] + (["--run-dir", str(tmp_path / "r")] if script == "train" else [])
    out = preloaded.run([PY, f"experiments/{script}.py", *args], cwd=ROOT, env=_env(), timeout=120)
    assert out.returncode == 2 and f"experiments/{script}.py --help" in out.stderr, out.stderr


def test_fault_point_is_inert_unless_named():
    code = textwrap.dedent("""
        from fv_sb3.lifecycle import fault_point
        fault_point("elsewhere"); print("alive", flush=True); fault_point("here"); print("not reached")
    """)
    out = subprocess.run([PY, "-c", code], env=_env(**{FAULT_ENV: "x,here"}), capture_output=True, text=True, timeout=60)
    assert out.returncode == -signal.SIGKILL and out.stdout == "alive\n"

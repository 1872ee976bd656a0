"""Exact resume: a run killed (kill -9) or stopped (Ctrl-C) at any point, then resumed, learns byte for byte
what the uninterrupted run learns; finished runs stay finished; bad run folders are refused with one line.

The training runs go through a forkserver (one process that imports the suite once, then forks a child per
run), so that each kill -9 hits a real process of its own without paying torch's import again.
"""

from __future__ import annotations

import hashlib
import importlib.util
import multiprocessing as mp
import os
import signal
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from fv_sb3.training.checkpoints import CheckpointError, CheckpointWarning, list_checkpoints, read_state
from fv_sb3.training.session import TrainConfig, resume, train

ROOT = Path(__file__).resolve().parents[1]
ROLLOUT = 2 * 4 * 32  # SB3 timesteps per PPO iteration: 2 copies x 4 drones x 32 steps (64 env steps)
WALL_CLOCK = ("time/fps", "time/time_elapsed")


def tiny(run_dir: Path, fast: bool = True, **kw) -> TrainConfig:
    """4 iterations of 2 copies x 32 steps, episodes of at most 20 steps, a checkpoint and a held-out
    evaluation (1 episode) every iteration."""
    base = dict(method="mappo", scenario="easy", env_steps=4 * 64, n_envs=2, seed=3, run_dir=str(run_dir),
                hyperparams=dict(n_steps=32, batch_size=64), env_overrides={"max_steps": 20}, eval_freq=64,
                eval_episodes=1, checkpoint_freq=64, final_eval=False, progress_bar=False, fast=fast)
    base.update(kw)
    return TrainConfig(**base)


class Stop(BaseCallback):
    """Stops its own process at a given point: ``how`` is ``kill`` (SIGKILL) or ``sigint`` (Ctrl-C), ``where``
    ``rollout`` (at SB3 timestep ``at``), ``update`` (in iteration ``at``'s update, before its second epoch) or
    ``checkpoint`` (right after the checkpoint at SB3 timestep ``at``). ``times`` signals to send."""

    def __init__(self, how: str, where: str, at: int, times: int = 1) -> None:
        super().__init__()
        self.sig = signal.SIGKILL if how == "kill" else signal.SIGINT
        self.where, self.at, self.times = where, at, times
        self.rollouts = 0

    def _signal(self) -> None:
        for _ in range(self.times):
            os.kill(os.getpid(), self.sig)

    def _on_step(self) -> bool:
        if self.where == "rollout" and self.num_timesteps == self.at:
            self._signal()
        return True

    def _on_rollout_start(self) -> None:
        if self.where == "checkpoint" and self.num_timesteps == self.at:
            self._signal()

    def _on_rollout_end(self) -> None:
        self.rollouts += 1
        if self.where == "update" and self.rollouts == self.at:
            shuffle, calls = np.random.permutation, []

            def permutation(n):  # one per epoch: the second is in the middle of the update
                calls.append(n)
                if len(calls) == 2:
                    np.random.permutation = shuffle
                    self._signal()
                return shuffle(n)

            np.random.permutation = permutation


def _child(cfg: TrainConfig, stop: tuple | None, resume_dir: str | None) -> None:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if resume_dir is not None:
        resume(resume_dir)
    else:
        train(cfg, callbacks=[Stop(*stop)] if stop else None, command=["test_resume"])


@pytest.fixture(scope="module")
def forks():
    """Run ``_child`` in a fresh fork of a process that has imported the suite; return its exit code."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["fv_sb3.training.session", "torch._dynamo", "test_resume"])

    def run(cfg: TrainConfig | None = None, stop: tuple | None = None, resume_dir: Path | None = None) -> int:
        p = ctx.Process(target=_child, args=(cfg, stop, None if resume_dir is None else str(resume_dir)))
        p.start()
        p.join(300)
        assert p.exitcode is not None, "the training process hung"
        return p.exitcode

    return run


@pytest.fixture(scope="module")
def reference(tmp_path_factory, forks):
    """The uninterrupted runs, fast path and SB3's loops."""
    runs = {}
    for fast in (True, False):
        run_dir = tmp_path_factory.mktemp("reference") / f"fast{fast}"
        assert forks(tiny(run_dir, fast)) == 0
        runs[fast] = run_dir
    return runs


def _members(model_zip: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(model_zip) as zf:
        return {n: zf.read(n) for n in ("policy.pth", "policy.optimizer.pth")}


def _progress(run_dir: Path) -> pd.DataFrame:
    df = pd.read_csv(run_dir / "progress.csv")
    return df[sorted(c for c in df.columns if c not in WALL_CLOCK)]


def assert_same_run(run_dir: Path, ref: Path) -> None:
    """The same parameters and optimizer state (bytes), eval.csv (bytes), progress.csv (but wall-clock columns)."""
    assert _members(run_dir / "final_model.zip") == _members(ref / "final_model.zip")
    assert (run_dir / "eval.csv").read_bytes() == (ref / "eval.csv").read_bytes()
    assert (run_dir / "best_model.json").read_bytes() == (ref / "best_model.json").read_bytes()
    a, b = _progress(run_dir), _progress(ref)
    assert list(a.columns) == list(b.columns) and len(a) == len(b) == 8  # 4 iterations, 4 evaluations
    pd.testing.assert_frame_equal(a, b)


CASES = [
    # (how, where, at), fast: kill -9 in a rollout, in an update, right after a checkpoint; Ctrl-C in both
    pytest.param(("kill", "rollout", 2 * ROLLOUT + 96), True, id="kill9-rollout-fast"),
    pytest.param(("kill", "rollout", 2 * ROLLOUT + 96), False, id="kill9-rollout-sb3"),
    pytest.param(("kill", "update", 2), True, id="kill9-update-fast"),
    pytest.param(("kill", "update", 2), False, id="kill9-update-sb3"),
    pytest.param(("kill", "checkpoint", 3 * ROLLOUT), True, id="kill9-after-checkpoint-fast"),
    pytest.param(("sigint", "update", 2), True, id="ctrl-c-update-fast"),
    pytest.param(("sigint", "rollout", ROLLOUT + 40), False, id="ctrl-c-rollout-sb3"),
    pytest.param(("sigint", "rollout", 2 * ROLLOUT + 8, 2), True, id="ctrl-c-twice-fast"),
]


@pytest.mark.parametrize("stop,fast", CASES)
def test_stopped_run_resumes_to_the_uninterrupted_run_byte_for_byte(tmp_path, forks, reference, stop, fast):
    run_dir = tmp_path / "run"
    code = forks(tiny(run_dir, fast), stop)
    if stop[0] == "kill":
        assert code == -signal.SIGKILL
    else:  # Ctrl-C: the process ends by itself, the run marked interrupted
        assert code == 0 and '"status": "interrupted"' in (run_dir / "result.json").read_text()
    assert not (run_dir / "final_model.zip").exists()
    assert forks(resume_dir=run_dir) == 0
    assert_same_run(run_dir, reference[fast])
    assert (run_dir / "command.txt").read_text().count("\n") == 2  # the first session, then the resume


def test_corrupt_newest_checkpoint_falls_back_to_the_previous_one(tmp_path, forks, reference):
    run_dir = tmp_path / "run"
    assert forks(tiny(run_dir), ("kill", "checkpoint", 3 * ROLLOUT)) == -signal.SIGKILL
    (steps_a, newest), (steps_b, previous) = list_checkpoints(run_dir)[-1], list_checkpoints(run_dir)[-2]
    assert (steps_a, steps_b) == (192, 128)
    newest.write_bytes(newest.read_bytes()[:5000])  # truncated
    with pytest.warns(CheckpointWarning) as seen:
        resume(run_dir)
    assert any(str(newest) in str(w.message) and str(previous) in str(w.message) for w in seen)
    assert_same_run(run_dir, reference[True])


def _corrupt_state(path: Path) -> None:
    """Rewrite the checkpoint with its run state cut short (a valid zip, an unreadable state)."""
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    members["fv_run_state.pkl"] = members["fv_run_state.pkl"][:100]
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)


def test_unusable_checkpoints_are_named_and_none_usable_names_the_folder(tmp_path, forks, reference):
    run_dir = tmp_path / "run"
    assert forks(tiny(run_dir), ("kill", "rollout", ROLLOUT + 16)) == -signal.SIGKILL
    (_, ckpt), = list_checkpoints(run_dir)
    _corrupt_state(ckpt)
    with pytest.raises(CheckpointError, match="run state is corrupt"):
        read_state(ckpt)
    with pytest.raises(CheckpointError, match=f"no usable checkpoint in {run_dir / 'checkpoints'}"):
        resume(run_dir)
    ckpt.write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        read_state(ckpt)


def _script(name: str):
    """``experiments/<name>.py`` imported as a module (once)."""
    key = f"experiments_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, ROOT / "experiments" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules[key]


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    """experiments/train.py's exit code, stdout and stderr, in this process."""
    try:
        code = _script("train").main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _digest(run_dir: Path) -> dict[str, str]:
    return {str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(run_dir.rglob("*"))
            if p.is_file()}


def test_a_finished_run_is_left_as_it_is(reference, capsys):
    run_dir = reference[True]
    before = _digest(run_dir)
    code, out, err = _cli(capsys, "--resume", "--run-dir", str(run_dir))
    assert code == 0 and f"{run_dir} is finished: 256 env steps" in out
    code, out, err = _cli(capsys, "--resume", "--run-dir", str(run_dir), "--env-steps", "192")
    assert code == 0 and "is finished" in out
    assert _digest(run_dir) == before  # byte for byte, command.txt included


def test_a_larger_budget_needs_extend_and_then_equals_the_longer_run(tmp_path, forks, reference, capsys):
    run_dir = tmp_path / "run"
    assert forks(tiny(run_dir)) == 0
    code, _, err = _cli(capsys, "--resume", "--run-dir", str(run_dir), "--env-steps", "320")
    assert code == 2 and "add --extend" in err and "Traceback" not in err
    assert err.count("\n") == 3  # usage, the message, the pointer to --help
    code, out, err = _cli(capsys, "--resume", "--run-dir", str(run_dir), "--env-steps", "320", "--extend")
    assert code == 0 and "finished: 320 env steps" in out
    longer = tmp_path / "longer"
    assert forks(tiny(longer, env_steps=320)) == 0
    assert _members(run_dir / "final_model.zip") == _members(longer / "final_model.zip")
    assert (run_dir / "eval.csv").read_bytes() == (longer / "eval.csv").read_bytes()


def _run_folder_copy(reference: Path, tmp_path: Path) -> Path:
    run_dir = tmp_path / "copy"
    run_dir.mkdir()
    for p in reference.iterdir():
        if p.is_file():
            (run_dir / p.name).write_bytes(p.read_bytes())
    (run_dir / "result.json").unlink()  # not finished: resume would read config.yml
    return run_dir


def _edit_config(path: Path, how: str) -> None:
    text = path.read_text()
    if how == "missing":
        path.unlink()
    elif how == "not-yaml":
        path.write_text("train: [unclosed\n")
    elif how == "not-utf8":
        path.write_bytes(text.encode() + b"# \xff\xfe\n")
    elif how == "no-train":
        path.write_text(text.replace("train:", "training:"))
    elif how == "missing-field":
        path.write_text("\n".join(line for line in text.splitlines() if not line.startswith("  seed:")))
    elif how == "unknown-field":
        path.write_text(text.replace("  seed: 3\n", "  seed: 3\n  sed: 4\n"))
    elif how == "bad-value":
        path.write_text(text.replace("  n_envs: 2\n", "  n_envs: two\n", 1))


@pytest.mark.parametrize("how,named", [
    ("missing", "config.yml does not exist"),
    ("not-yaml", "while parsing a flow sequence at line 1, column 8"),
    ("not-utf8", "not UTF-8 text"),
    ("no-train", "no 'train:' section"),
    ("missing-field", "missing seed"),
    ("unknown-field", "unknown sed"),
    ("bad-value", "n_envs='two'"),
])
def test_resume_refuses_a_bad_config_yml_naming_the_file(reference, tmp_path, capsys, how, named):
    run_dir = _run_folder_copy(reference[True], tmp_path)
    _edit_config(run_dir / "config.yml", how)
    code, _, err = _cli(capsys, "--resume", "--run-dir", str(run_dir))
    assert code == 2 and named in err and "config.yml" in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv,named", [
    (["--resume"], "--resume needs --run-dir"),
    (["--resume", "--run-dir", "RUN", "--method", "ippo"], "--method, --n-envs cannot be given with it"),
    (["--extend", "--run-dir", "RUN"], "--extend goes with --resume"),
    (["--run-dir", "FILE/run"], "is a file, not a folder"),
    (["--run-dir", "/proc/fv_sb3_run"], "the folder cannot be made or written there"),
    (["--run-dir", "RUN"], "already holds a run (checkpoints): continue it with --resume"),
    (["--hyperparams", "BADYAML"], "flow sequence at line 2, column 13"),
    (["--hyperparams", "LATIN1"], "not UTF-8 text (byte 0xe9 on line 2)"),
])
def test_cli_refuses_bad_input_in_one_line_before_any_work(tmp_path, capsys, argv, named):
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "model_64_env_steps.zip").write_bytes(b"x")
    (tmp_path / "FILE").write_text("a file")
    (tmp_path / "bad.yml").write_text("default:\n  n_epochs: [4\n")
    (tmp_path / "latin1.yml").write_bytes("default:\n  # r\xe9glages\n  n_epochs: 4\n".encode("latin-1"))
    names = {"RUN": str(run_dir), "FILE/run": str(tmp_path / "FILE" / "run"), "BADYAML": str(tmp_path / "bad.yml"),
             "LATIN1": str(tmp_path / "latin1.yml")}
    before = _digest(tmp_path)
    code, out, err = _cli(capsys, *[names.get(a, a) for a in argv], "--env-steps", "64", "--n-envs", "1")
    assert code == 2 and named in err and "Traceback" not in err, err
    assert _digest(tmp_path) == before


def test_a_bad_hyperparameter_file_names_itself_and_the_line(tmp_path):
    from fv_sb3.marl.hyperparams import load_hyperparams

    f = tmp_path / "hp.yml"
    f.write_text("default:\n  n_steps: 16\n   batch_size: 8\n")
    with pytest.raises(ValueError, match=rf"hyperparameter file {f}, line 3, column \d+: malformed YAML"):
        load_hyperparams("mappo", file=f)
    f.write_text("- a list\n")
    with pytest.raises(ValueError, match="expected a mapping with a 'default:' block"):
        load_hyperparams("mappo", file=f)

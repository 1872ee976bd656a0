"""Checkpoints that continue a run exactly: a resumed run learns the same parameters, byte for byte.

A checkpoint is one file, ``checkpoints/model_<env_steps>_env_steps.zip`` (named by the simulator steps
trained on, as the CLI counts them): the SB3 model zip (parameters and optimizer state) plus a member
``fv_run_state.pkl`` holding everything else the run needs to go on as if it had never stopped:

- the model's counters and buffers SB3 does not restore on load: ``num_timesteps``, ``_n_updates``,
  ``_current_progress_remaining``, ``_last_obs``, ``_last_episode_starts``, the LSTM states,
  ``ep_info_buffer``;
- every random state: numpy's global generator (``np.random.permutation`` draws the minibatches),
  torch's, Python's ``random``, the action space's;
- the VecEnv: each env copy's full state with its own generator, the seed counters, VecMonitor's
  counters (:func:`fv_sb3.marl.vec_env.get_vec_env_state`);
- the callbacks' counters, the best held-out score and the bytes of ``best_model.zip`` then;
- the logger: the values recorded but not yet written, and how many rows ``progress.csv`` and
  ``eval.csv`` had (a resumed run drops the rows after them: they belong to the lost part).

Checkpoints are taken at the start of a rollout (between two PPO iterations), where nothing is half
done; the file is written under a temporary name and renamed, so a kill leaves the previous file or
the new one. The final model (``final_model.zip``) carries the same state, so a finished run can be
extended exactly. :func:`newest_checkpoint` picks the newest usable checkpoint, falling back (with a
:class:`CheckpointWarning`) past a corrupt one.

Ctrl-C (SIGINT) during training is deferred to the next rollout start (:class:`DeferredInterrupt`):
a checkpoint is written there and training stops; a second Ctrl-C stops at once, the newest
checkpoint on disk staying the run's state. A kill -9 leaves the newest checkpoint.
"""

from __future__ import annotations

import contextlib
import pickle
import random
import re
import signal
import sys
import types
import warnings
import zipfile
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from fv_sb3.io import atomic_path
from fv_sb3.marl.saved_models import ModelFileError, read_model_data

CHECKPOINTS = "checkpoints"
STATE_MEMBER = "fv_run_state.pkl"
STATE_FORMAT = 1
_NAME = re.compile(r"^model_(\d+)_env_steps\.zip$")

_MODEL_ATTRS = (
    "num_timesteps", "_n_updates", "_episode_num", "_current_progress_remaining", "_last_obs",
    "_last_episode_starts", "_last_original_obs", "_last_lstm_states", "ep_success_buffer", "last_eval",
)
"""Model attributes a checkpoint restores after SB3's load (which resets some of them)."""


class CheckpointError(ValueError):
    """A checkpoint (or a run folder's set of them) that cannot be resumed from."""


class CheckpointWarning(UserWarning):
    """A checkpoint was skipped (corrupt), or a resumed run's setting differs from its first session's."""


def checkpoint_name(env_steps: int) -> str:
    """File name of the checkpoint taken after ``env_steps`` simulator steps: ``model_<env_steps>_env_steps.zip``."""
    return f"model_{int(env_steps)}_env_steps.zip"


def list_checkpoints(run_dir: str | Path) -> list[tuple[int, Path]]:
    """``(env_steps, path)`` of the run's checkpoints, oldest first."""
    folder = Path(run_dir) / CHECKPOINTS
    found = [(int(m.group(1)), p) for p in folder.glob("model_*_env_steps.zip") if (m := _NAME.match(p.name))]
    return sorted(found)


# ---- the state -------------------------------------------------------------------------------------


def rng_state(model: Any = None) -> dict[str, Any]:
    """Every random state training draws from."""
    state: dict[str, Any] = {"numpy": np.random.get_state(), "torch": th.get_rng_state(), "python": random.getstate()}
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    space = getattr(model, "action_space", None)
    if space is not None and getattr(space, "_np_random", None) is not None:
        state["action_space"] = space.np_random.bit_generator.state
    return state


def set_rng_state(state: Mapping[str, Any], model: Any = None) -> None:
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    random.setstate(state["python"])
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])
    space = getattr(model, "action_space", None)
    if "action_space" in state and space is not None:
        space.np_random.bit_generator.state = state["action_space"]


def model_state(model: Any) -> dict[str, Any]:
    """The model attributes of :data:`_MODEL_ATTRS` it has, and its episode-info buffer."""
    state = {k: getattr(model, k) for k in _MODEL_ATTRS if hasattr(model, k)}
    state["ep_info_buffer"] = list(model.ep_info_buffer) if model.ep_info_buffer is not None else None
    state["stats_window_size"] = model._stats_window_size
    return state


def set_model_state(model: Any, state: Mapping[str, Any]) -> None:
    for k in _MODEL_ATTRS:
        if k in state:
            setattr(model, k, state[k])
    buf = state.get("ep_info_buffer")
    model.ep_info_buffer = None if buf is None else deque(buf, maxlen=state["stats_window_size"])


def save_checkpoint(path: str | Path, model: Any, state: Mapping[str, Any]) -> Path:
    """Write the model zip with ``state`` inside it (member ``fv_run_state.pkl``) to ``path``, atomically."""
    path = Path(path)
    payload = pickle.dumps({"format": STATE_FORMAT, **state}, protocol=pickle.HIGHEST_PROTOCOL)
    with atomic_path(path) as tmp:
        model.save(tmp)
        with zipfile.ZipFile(tmp, "a", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(STATE_MEMBER, payload)
    return path


def has_state(path: str | Path) -> bool:
    """Whether ``path`` is a zip holding a run state (a checkpoint, or a final model saved by training)."""
    try:
        with zipfile.ZipFile(path) as zf:
            return STATE_MEMBER in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def read_state(path: str | Path) -> dict[str, Any]:
    """The run state of a checkpoint, after checking the whole file.

    :raises CheckpointError: saying what is wrong (not a zip, truncated, a member failing its CRC, no or a
        corrupt state member)
    """
    path = Path(path)
    try:
        read_model_data(path)  # a loadable SB3 zip, every member's CRC checked
        with zipfile.ZipFile(path) as zf:
            if STATE_MEMBER not in zf.namelist():
                raise CheckpointError(f"{path} holds no run state ({STATE_MEMBER}): it is a model, not a checkpoint")
            raw = zf.read(STATE_MEMBER)
    except ModelFileError as exc:
        raise CheckpointError(str(exc)) from None
    except (OSError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path} is truncated or corrupt ({exc})") from None
    try:
        state = pickle.loads(raw)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a corrupt state
        raise CheckpointError(f"{path}: its run state is corrupt ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{path}: its run state is not of format {STATE_FORMAT} (saved by another version)")
    return state


def newest_checkpoint(run_dir: str | Path, extra: list[Path] | None = None) -> tuple[Path, dict[str, Any]]:
    """The newest usable checkpoint of ``run_dir`` and its state.

    A corrupt newest checkpoint is skipped with a :class:`CheckpointWarning` naming it and the one used.

    :param extra: other candidates (the final model), ordered with the checkpoints by their env steps
    :raises CheckpointError: naming the folder, when no checkpoint is usable
    """
    run_dir = Path(run_dir)
    found = list_checkpoints(run_dir)
    for p in extra or []:
        if p.is_file():
            found.append((10**18, p))  # checked below; its state tells its steps
    found.sort(key=lambda x: x[0])
    if not found:
        raise CheckpointError(f"{run_dir / CHECKPOINTS} has no checkpoint (model_<env_steps>_env_steps.zip) to resume from; "
                              "start the run again (a new --run-dir, or delete this one)")
    skipped: list[tuple[Path, str]] = []
    for _, path in reversed(found):
        try:
            state = read_state(path)
        except CheckpointError as exc:
            skipped.append((path, str(exc)))
            continue
        for bad, why in skipped:
            warnings.warn(f"checkpoint {bad} is unusable ({why}); resuming from {path} instead",
                          CheckpointWarning, stacklevel=2)
        return path, state
    newest, why = skipped[0]
    raise CheckpointError(f"no usable checkpoint in {run_dir / CHECKPOINTS} ({len(skipped)} checked, all unusable; "
                          f"the newest: {why}); start the run again")


# ---- taking checkpoints ----------------------------------------------------------------------------


class StopAtCheckpoint(Exception):
    """Raised from a rollout start after the checkpoint a Ctrl-C asked for: training stops there."""

    def __init__(self, path: Path) -> None:
        super().__init__(str(path))
        self.path = path


class DeferredInterrupt:
    """Ctrl-C (SIGINT) deferred to the next rollout start while the block runs (main thread only).

    The first Ctrl-C sets :attr:`requested` and prints what happens; a second one raises
    ``KeyboardInterrupt`` at once. Outside the main thread, or where SIGINT is ignored, nothing is installed.
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: types.FrameType | None) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C: KeyboardInterrupt
        print("\nCtrl-C: stopping at the end of this PPO iteration with a checkpoint "
              "(Ctrl-C again to stop now; the run then resumes from its newest checkpoint)", file=sys.stderr)

    @contextlib.contextmanager
    def installed(self) -> Iterator[DeferredInterrupt]:
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # the process ignores Ctrl-C (a pool worker): so do we
            yield self
            return
        try:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        except ValueError:  # not the main thread
            yield self
            return
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, self._previous if self._previous is not None else signal.SIG_DFL)


class RolloutCheckpoints(BaseCallback):
    """Checkpoints ``checkpoints/model_<env_steps>_env_steps.zip`` taken between two PPO iterations.

    A checkpoint is saved at the start of the first rollout at or past each multiple of
    ``every_timesteps``, and at the next rollout start after a Ctrl-C (then training stops). SB3's
    own ``CheckpointCallback`` saves mid-rollout, which cannot be continued exactly.

    :param run_dir: the run folder
    :param every_timesteps: SB3 timesteps between checkpoints (0: only on Ctrl-C)
    :param n_agents: drones per copy (env steps = timesteps / N)
    :param state_fn: the run state to save with the model (see the module docstring)
    :param interrupt: the deferred Ctrl-C of this invocation
    """

    def __init__(self, run_dir: Path, every_timesteps: int, n_agents: int, state_fn: Callable[[], dict[str, Any]],
                 interrupt: DeferredInterrupt | None = None) -> None:
        super().__init__()
        self.run_dir, self.every, self.n_agents = Path(run_dir), int(every_timesteps), int(n_agents)
        self.state_fn = state_fn
        self.interrupt = interrupt
        self.iterations = 0
        """PPO iterations of the run so far (rollouts collected)"""
        self.next_at: int | None = None
        """SB3 timesteps of the next periodic checkpoint"""
        self.last: Path | None = None

    def _init_callback(self) -> None:
        if self.next_at is None:
            self._schedule()

    def _schedule(self) -> None:
        self.next_at = (self.model.num_timesteps // self.every + 1) * self.every if self.every else None

    def _on_rollout_start(self) -> None:
        stop = self.interrupt is not None and self.interrupt.requested
        if stop or (self.next_at is not None and self.model.num_timesteps >= self.next_at):
            self.save()
            if self.every and self.next_at is not None and self.model.num_timesteps >= self.next_at:
                self._schedule()
        if stop:
            raise StopAtCheckpoint(self.last)  # type: ignore[arg-type]

    def _on_rollout_end(self) -> None:
        self.iterations += 1

    def _on_step(self) -> bool:
        return True

    def save(self) -> Path:
        path = self.run_dir / CHECKPOINTS / checkpoint_name(self.model.num_timesteps // self.n_agents)
        self.last = save_checkpoint(path, self.model, self.state_fn())
        return path

    def get_state(self) -> dict[str, Any]:
        return {"iterations": self.iterations, "next_at": self.next_at}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.iterations = int(state["iterations"])
        self.next_at = state["next_at"] if self.every else None


__all__ = [
    "CHECKPOINTS", "STATE_MEMBER", "CheckpointError", "CheckpointWarning", "DeferredInterrupt", "RolloutCheckpoints",
    "StopAtCheckpoint", "checkpoint_name", "has_state", "list_checkpoints", "model_state", "newest_checkpoint",
    "read_state", "rng_state", "save_checkpoint", "set_model_state", "set_rng_state",
]

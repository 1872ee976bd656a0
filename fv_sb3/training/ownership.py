"""Who may use a run folder: the files that make it hold a run, the check a new run makes, and clearing it.

A folder holding any run file (:data:`RUN_FILES`, TensorBoard events, a write a kill cut short) holds a
run, finished or not: a new run there is refused (:func:`check_new_run`) unless the caller clears it
first (:func:`clear_run_dir`, ``train.py --overwrite``); a run continues only through ``--resume``.
The lock of the process that owns the folder while it trains is :func:`fv_sb3.training.locks.folder_lock`.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from fv_sb3.training.callbacks import BEST_MODEL, BEST_MODEL_JSON
from fv_sb3.training.checkpoints import CHECKPOINTS
from fv_sb3.training.imitation import BC_MODEL, IMITATION_JSON
from fv_sb3.training.run_folder import COMMAND, CONFIG, EVAL_CSV, FINAL_MODEL, PROGRESS, RESULT, VERSIONS, prepare_run_dir

__all__ = ["RUN_FILES", "check_new_run", "clear_run_dir", "run_env_problem", "run_files"]

RUN_FILES = (CONFIG, COMMAND, VERSIONS, PROGRESS, EVAL_CSV, RESULT, FINAL_MODEL, BEST_MODEL, BEST_MODEL_JSON, CHECKPOINTS,
             IMITATION_JSON, BC_MODEL)
"""What makes a folder hold a run (with TensorBoard's ``events.out.tfevents.*``): a new run is refused there."""


def run_files(run_dir: str | Path) -> list[str]:
    """The names of the run files (:data:`RUN_FILES`, TensorBoard events, unfinished writes) in ``run_dir``."""
    path = Path(run_dir)
    found = [n for n in RUN_FILES if (path / n).exists()]
    return found + sorted(p.name for pattern in ("events.out.tfevents.*", ".*.tmp") for p in path.glob(pattern))


def clear_run_dir(run_dir: str | Path) -> list[str]:
    """Delete the run files of ``run_dir`` (:func:`run_files`; other files stay); return their names."""
    path = Path(run_dir)
    names = run_files(path)
    for name in names:
        target = path / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)
    return names


def check_new_run(run_dir: str | Path) -> Path:
    """Make ``run_dir`` and check it can take a new run: writable, and holding no run (finished or not, with
    or without checkpoints: :func:`run_files`).

    :raises ValueError: naming the folder, what it holds and what to do instead
    """
    path = prepare_run_dir(run_dir)
    found = run_files(path)
    if found:
        shown = ", ".join(found[:4]) + (f" and {len(found) - 4} more" if len(found) > 4 else "")
        raise ValueError(f"run_dir={str(path)!r} already holds a run ({shown}): continue it with --resume "
                         "(resume()), clear it with --overwrite (overwrite=True), or choose another run_dir")
    return path


def run_env_problem(run_dir: str | Path, scenario: str, env_overrides: Mapping[str, Any]) -> str | None:
    """Why the run in ``run_dir`` cannot stand for a run on ``scenario`` with ``env_overrides`` (its ``config.yml``
    records another preset or other env options), in one line; None when it can, or when ``run_dir`` holds no run."""
    path = Path(run_dir) / CONFIG
    try:
        train = (yaml.safe_load(path.read_text(encoding="utf-8")) or {})["train"]
        recorded = (train["scenario"], dict(train.get("env_overrides") or {}))
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None
    asked = (scenario, dict(env_overrides))
    if json.dumps(recorded, sort_keys=True, default=str) == json.dumps(asked, sort_keys=True, default=str):
        return None
    return (f"{run_dir} holds a run of scenario {recorded[0]} with env options {recorded[1]} (recorded), not {asked[0]} with "
            f"{asked[1]} (asked): use another --out, the same --scenario / --env-config / --set, or delete that run")


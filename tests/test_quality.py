"""Long checks, run by hand (``make test-slow``, ``pytest -m slow``): MAPPO at the paper budget.

Five seeds of 200k env steps train in ~3 minutes with two workers on this 2-core machine.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fv_sb3.analysis.reports import RELEASE_MAPPO
from fv_sb3.study.grid import run_grid
from fv_sb3.study.jobs import AblationSettings, build_grid

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "reports" / "network_aware" / "runs"
RELEASE_REWARD, RELEASE_COMPLETION = RELEASE_MAPPO["episode_reward_mean"], RELEASE_MAPPO["completion_rate"]
SEEDS = [0, 1, 2, 3, 4]


@pytest.mark.slow
def test_mappo_at_the_paper_budget_reaches_the_release_and_reproduces_the_committed_runs(tmp_path):
    """Five MAPPO seeds at the paper budget match the release's reward and reach its completion, and each seed's held-out
    learning curve (``eval.csv``) is byte for byte the committed one. The byte-for-byte part holds on one machine
    type and torch build (an x86-64 CPU with the torch of ``constraints.txt``): another BLAS, CPU or torch version
    may round a matrix product differently, and the curves then drift apart while the quality bounds still hold."""
    jobs = build_grid(tmp_path, ["network_aware"], ["mappo"], SEEDS)
    rep = run_grid(jobs, AblationSettings(), n_jobs=2, progress=False)
    assert not rep.failed and len(rep.finished) == len(SEEDS)
    rewards, completion = [], []
    for seed in SEEDS:
        folder = tmp_path / "network_aware" / "runs" / f"mappo_s{seed}"
        result = json.loads((folder / "result.json").read_text())
        assert result["train"]["env_steps"] >= 200_000
        episodes = result["per_episode"]
        assert len(episodes) == 10
        rewards += [e["episode_reward"] for e in episodes]
        completion += [e["completion_rate"] for e in episodes]
        # the same seed gives the same held-out learning curve as the committed run, byte for byte
        assert (folder / "train" / "eval.csv").read_bytes() == (COMMITTED / f"mappo_s{seed}" / "train" / "eval.csv").read_bytes()
    # the release's mean reward within sampling error (one-sided 5%, its 5 x 10 episodes' std of 58.0), its
    # completion reached
    assert np.mean(rewards) >= RELEASE_REWARD - 1.645 * RELEASE_MAPPO["episode_reward_std"] / np.sqrt(len(rewards)), np.mean(rewards)
    assert np.mean(completion) >= RELEASE_COMPLETION, np.mean(completion)

"""The figures of a study: Fig. 4 (held-out learning curves, mean and 95% interval over seeds, read from each
run's ``eval.csv``) and Fig. 3 (one episode's network: bandwidth, latency, connectivity)."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from fv_sb3.analysis.names import display_name
from fv_sb3.analysis.stats import t_interval
from fv_sb3.env import parallel_env
from fv_sb3.env.layout import (
    BANDWIDTH_SCALE_MBPS,
    F_BANDWIDTH,
    F_CONNECTED,
    F_LATENCY,
    HEURISTIC_SEED_BASE,
    LATENCY_SCALE_MS,
)
from fv_sb3.evaluation.heuristics import make_policy
from fv_sb3.io import atomic_write_png
from fv_sb3.study.jobs import study_dir
from fv_sb3.training.run_folder import RunFileError, read_eval_csv

__all__ = ["fig3_network", "fig4_learning_curves", "learning_curves", "network_trace"]

logger = logging.getLogger(__name__)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def learning_curves(out: str | Path, scenario: str, method: str, seeds: Sequence[int] | None = None,
                    columns: Sequence[str] = ("episode_reward_mean", "completion_rate"),
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """(env_steps, [seeds x evals x columns]) from each seed's ``train/eval.csv``, at the steps every seed
    reached; None if absent.

    :param seeds: the training seeds to read (default: every ``<method>_s<seed>`` folder)
    :param columns: the ``eval.csv`` columns to read (default: reward and completion)
    """
    curves = []
    runs = study_dir(out, scenario) / "runs"
    paths = (sorted(p for p in runs.glob(f"{method}_s*/train/eval.csv")
                    if p.parent.parent.name[len(method) + 2:].isdigit())  # not the runs of a row <method>_s<suffix>
             if seeds is None else sorted(runs / f"{method}_s{s}" / "train" / "eval.csv" for s in seeds))
    for path in paths:
        if not path.is_file():
            continue
        try:
            rows = read_eval_csv(path, columns)
        except RunFileError as exc:
            logger.warning("warning: %s; its learning curve is left out", exc)
            continue
        curves.append({int(r["env_steps"]): tuple(r[c] for c in columns) for r in rows})
    if not curves:
        return None
    steps = sorted(set.intersection(*(set(c) for c in curves)))
    if not steps:
        return None
    data = np.array([[c[s] for s in steps] for c in curves])  # seeds x steps x columns
    return np.array(steps), data


def fig4_learning_curves(out: str | Path, scenario: str, methods: Sequence[str], path: Path, episodes: int = 10,
                         seeds: Mapping[str, Sequence[int]] | None = None) -> bool:
    """Fig. 4: held-out reward and completion vs env steps, mean and 95% t-band over seeds.

    :param seeds: method -> the training seeds to draw (default: every seed folder of the method)
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    drawn = False
    for m in methods:
        lc = learning_curves(out, scenario, m, None if seeds is None else seeds.get(m, ()))
        if lc is None:
            continue
        steps, data = lc
        n = data.shape[0]
        for j, ax in enumerate(axes):
            mean, low, high = t_interval(data[:, :, j])
            (line,) = ax.plot(steps, mean, label=f"{display_name(m)} (n={n} seeds)")
            if n > 1:
                ax.fill_between(steps, low, high, alpha=0.2, color=line.get_color(), lw=0)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    axes[0].set_ylabel("held-out episode reward (team)")
    axes[1].set_ylabel("held-out completion %")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Fig. 4 ({scenario}): learning curves, mean and 95% t-interval over seeds ({episodes} held-out episodes per point)")
    fig.tight_layout()
    atomic_write_png(path, fig, dpi=110)
    plt.close(fig)
    return True


def network_trace(scenario: str, seed: int = HEURISTIC_SEED_BASE, steps: int | None = None) -> dict[str, np.ndarray]:
    """Per-drone bandwidth (Mbit/s), latency (ms) and connectivity over one episode, read from observations.

    The onboard-only policy keeps every chunk on the drone so the episode runs its full length; the
    network does not depend on the actions.
    """
    env = parallel_env(scenario=scenario)
    policy = make_policy("onboard", seed=seed)
    obs, _ = env.reset(seed=seed)
    policy.reset(env)
    agents = list(env.possible_agents)
    bw, lat, con = [], [], []
    t = 0
    while env.agents and (steps is None or t < steps):
        bw.append([obs[a][F_BANDWIDTH] * BANDWIDTH_SCALE_MBPS if a in obs else np.nan for a in agents])
        lat.append([obs[a][F_LATENCY] * LATENCY_SCALE_MS if a in obs else np.nan for a in agents])
        con.append([obs[a][F_CONNECTED] if a in obs else np.nan for a in agents])
        obs, *_ = env.step(policy.act(obs))
        t += 1
    env.close()
    return {"agents": np.array(agents), "bandwidth": np.array(bw), "latency": np.array(lat), "connected": np.array(con)}


def fig3_network(scenario: str, path: Path, seed: int = HEURISTIC_SEED_BASE) -> None:
    """Fig. 3: (a) per-drone bandwidth, (b) aggregate bandwidth, (c) latency, (d) connectivity over time."""
    plt = _plt()
    tr = network_trace(scenario, seed)
    t = np.arange(len(tr["bandwidth"]))
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for i, a in enumerate(tr["agents"]):
        ax[0, 0].plot(t, tr["bandwidth"][:, i], lw=0.9, label=a)
        ax[1, 0].plot(t, np.where(tr["connected"][:, i] > 0, tr["latency"][:, i], np.nan), lw=0.9, label=a)
        ax[1, 1].step(t, tr["connected"][:, i] + 1.2 * i, where="post", lw=0.9, label=a)
    ax[0, 1].plot(t, np.nansum(tr["bandwidth"], axis=1), color="k", lw=1)
    ax[0, 1].plot(t, np.nanmean(tr["bandwidth"], axis=1), color="tab:gray", lw=1, ls="--")
    ax[0, 0].set_title("(a) per-drone bandwidth (Mbit/s)")
    ax[0, 1].set_title("(b) aggregate bandwidth: sum (solid), mean (dashed)")
    ax[1, 0].set_title("(c) per-drone link latency (ms), gaps: disconnected")
    ax[1, 1].set_title(f"(d) connected (1) / not (0), drones offset; {np.nanmean(tr['connected']) * 100:.0f}% up")
    ax[1, 1].set_yticks([1.2 * i + 0.5 for i in range(len(tr["agents"]))], tr["agents"])
    ax[0, 0].legend(fontsize=7, ncol=2)
    for a in ax[1]:
        a.set_xlabel("env step")
    fig.suptitle(f"Fig. 3 ({scenario}, env seed {seed}): network conditions read from the drones' observations")
    fig.tight_layout()
    atomic_write_png(path, fig, dpi=110)
    plt.close(fig)

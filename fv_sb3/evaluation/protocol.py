"""The evaluation protocol (``docs/simulator.md#metrics``): roll a policy for N seeded episodes and aggregate the KPIs.

Episode ``i`` runs on env seed ``seed + i``. Two protocols (:data:`PROTOCOLS`): the heuristics' reference
protocol, 30 episodes from seed 42, and the learned rows' held-out one, 10 episodes from seed 10 000
(no training episode ever uses those seeds). Only the
env's infos are read: the ``episode`` dict every agent's info carries on the final step. The result
holds, with percentages on a 0-100 scale:

- ``completion_rate``, ``on_time_rate``, ``deadline_violation``, ``battery_usage``: means over
  episodes, each with a ``*_std`` (ddof 1);
- ``episode_reward_mean``, ``episode_reward_std`` (ddof 1) of the team reward summed over an episode;
- ``mean_latency`` (``mean_latency_std``): mean over episodes of each episode's mean chunk latency
  (0 for an episode that processes no chunk), as the release's tables report it;
- ``median_latency``: **the release's definition**, which is that same mean of per-episode mean
  latencies (its table's "median" column); ``true_median_latency``: the median pooled over every
  processed chunk of every episode, and ``pooled_mean_latency`` the pooled mean;
- ``episode_length_mean`` (``episode_length_std``);
- ``actions``: ``{local, edge, cloud}`` shares over every drone-step (empty queues included, as the
  release counts); ``decision_actions``: shares over decisions only (drone-steps with a non-empty
  queue); ``action_counts`` and ``decision_action_counts``: the raw pooled counts;
- ``chunks_total``, ``chunks_processed``, ``chunks_lost``, ``chunks_unfinished``: sums over episodes;
- ``per_episode``: the list of per-episode KPI dicts (env's ``episode`` info, without its latency
  list, plus ``seed``), for IQM / bootstrap statistics;
- ``policy``, ``scenario``, ``episodes``, ``seed``, ``env_overrides``: what was run.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from fv_sb3.env import parallel_env
from fv_sb3.env.layout import ACTIONS, EVAL_SEED_BASE, HEURISTIC_SEED_BASE
from fv_sb3.evaluation.heuristics import make_policy

__all__ = ["evaluate", "KPI_KEYS", "PROTOCOLS", "Protocol", "protocol_for", "summarize"]


@dataclass(frozen=True)
class Protocol:
    """An evaluation protocol: ``episodes`` episodes, episode i on env seed ``seed + i``."""

    name: str
    episodes: int
    seed: int

    def describe(self, episodes: int | None = None, seed: int | None = None) -> str:
        """``learned protocol: 10 episodes, env seeds 10000 + i`` (with the episodes and seed actually used, if given)."""
        n, s = episodes or self.episodes, self.seed if seed is None else seed
        changed = " (changed)" if (n, s) != (self.episodes, self.seed) else ""
        return f"{self.name} protocol{changed}: {n} episodes, env seeds {s} + i"


PROTOCOLS: dict[str, Protocol] = {
    "learned": Protocol("learned", 10, EVAL_SEED_BASE),
    "heuristic": Protocol("heuristic", 30, HEURISTIC_SEED_BASE),
}
"""The learned rows' held-out protocol (a trained model's final evaluation, Table III's learned rows) and the
heuristics' reference protocol (Table III's heuristic rows)."""


def protocol_for(policy: str, choice: str = "auto") -> Protocol:
    """The protocol a policy is evaluated under, as Table III does: ``choice`` (a name of :data:`PROTOCOLS`), or
    with ``auto`` the learned one for a saved model (``PATH.zip``) or an exported actor (``PATH.onnx``), the
    heuristics' for anything else (a heuristic, a planner, a policy of your own)."""
    if choice == "auto":
        choice = "learned" if str(policy).endswith((".zip", ".onnx")) else "heuristic"
    return PROTOCOLS[choice]

KPI_KEYS: tuple[str, ...] = (
    "completion_rate",
    "on_time_rate",
    "deadline_violation",
    "episode_reward_mean",
    "episode_reward_std",
    "mean_latency",
    "median_latency",
    "battery_usage",
    "episode_length_mean",
    "actions",
    "decision_actions",
)
"""The KPI keys of ``docs/simulator.md#metrics`` that every evaluation result carries (and the CLI's JSON)."""

_CHUNK_KEYS = ("chunks_total", "chunks_processed", "chunks_lost", "chunks_unfinished")
_MEAN_KEYS = ("completion_rate", "on_time_rate", "deadline_violation", "battery_usage", "mean_latency")


def _accepts_seed(policy: Any) -> bool:
    try:
        parameters = inspect.signature(policy.reset).parameters
    except (TypeError, ValueError):
        return False
    return "seed" in parameters or any(p.kind is p.VAR_KEYWORD for p in parameters.values())


def _std(values: list[float]) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _shares(counts: Mapping[str, float]) -> dict[str, float]:
    total = sum(counts.values())
    return {a: (100.0 * counts[a] / total if total else 0.0) for a in ACTIONS}


def run_episode(env: Any, policy: Any, seed: int, pass_seed: bool) -> dict[str, Any]:
    """Play one episode of ``env`` on ``seed``; return the env's ``episode`` info dict."""
    observations, _ = env.reset(seed=seed)
    if pass_seed:
        policy.reset(env, seed=seed)
    else:
        policy.reset(env)
    act, step = policy.act, env.step
    infos: dict[str, Any] = {}
    while env.agents:
        observations, _, _, _, infos = step(act(observations))
    for info in infos.values():
        if "episode" in info:
            return info["episode"]
    raise RuntimeError(
        "the env ended an episode without an 'episode' entry in its final infos; "
        "fv_sb3.env must report the episode KPIs there (docs/simulator.md#metrics)"
    )


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate per-episode KPI dicts (the env's ``episode`` infos) into the protocol's KPIs."""
    if not episodes:
        raise ValueError("summarize needs at least one episode")
    out: dict[str, Any] = {}
    for key in _MEAN_KEYS:
        values = [float(e[key]) for e in episodes]
        out[key] = float(np.mean(values))
        out[f"{key}_std"] = _std(values)
    rewards = [float(e["episode_reward"]) for e in episodes]
    out["episode_reward_mean"] = float(np.mean(rewards))
    out["episode_reward_std"] = _std(rewards)
    # The release's "median latency" column: the mean of per-episode mean latencies.
    out["median_latency"] = out["mean_latency"]
    pooled = [float(x) for e in episodes for x in e.get("latencies", ())]
    out["true_median_latency"] = float(np.median(pooled)) if pooled else 0.0
    out["pooled_mean_latency"] = float(np.mean(pooled)) if pooled else 0.0
    lengths = [float(e["episode_length"]) for e in episodes]
    out["episode_length_mean"] = float(np.mean(lengths))
    out["episode_length_std"] = _std(lengths)
    for kind in ("action_counts", "decision_action_counts"):
        counts = {a: int(sum(e[kind][a] for e in episodes)) for a in ACTIONS}
        out[kind] = counts
        out[kind.replace("_counts", "s")] = _shares(counts)  # actions, decision_actions
    for key in _CHUNK_KEYS:
        out[key] = int(sum(e.get(key, 0) for e in episodes))
    out["per_episode"] = [_jsonable({k: v for k, v in e.items() if k != "latencies"}) for e in episodes]
    return out


def evaluate(
    policy: Any,
    scenario: str = "network_aware",
    episodes: int = 30,
    seed: int = 42,
    env_overrides: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Evaluate ``policy`` on ``scenario`` under the reference protocol.

    :param policy: a policy object (``obs_layout``, ``reset(env[, seed])``, ``act(obs)``; see
        :mod:`fv_sb3.evaluation.heuristics`) or the name of a heuristic.
    :param scenario: env preset name (``fv_sb3.env.list_presets()``).
    :param episodes: number of episodes; episode ``i`` runs on env seed ``seed + i``.
    :param seed: seed of the first episode.
    :param env_overrides: env option values that override the preset's.
    :param progress: show a progress bar over episodes.
    :return: the KPI dict described in this module's docstring.
    """
    if isinstance(policy, str):
        policy = make_policy(policy, seed=seed)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    overrides = dict(env_overrides or {})
    layout = getattr(policy, "obs_layout", "local")
    env = parallel_env(scenario=scenario, obs_layout=layout, **overrides)
    pass_seed = _accepts_seed(policy)
    seeds = range(seed, seed + episodes)
    if progress:
        seeds = tqdm(seeds, desc=f"{getattr(policy, 'name', type(policy).__name__)}", leave=False)
    per_episode = []
    try:
        for episode_seed in seeds:
            kpis = dict(run_episode(env, policy, episode_seed, pass_seed))
            kpis["seed"] = episode_seed
            per_episode.append(kpis)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    out = summarize(per_episode)
    out.update(
        policy=getattr(policy, "name", type(policy).__name__),
        scenario=scenario,
        episodes=episodes,
        seed=seed,
        env_overrides=_jsonable(overrides),
    )
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)

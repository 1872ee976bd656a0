"""Behaviour cloning before PPO: the actor starts as a copy of a teacher policy (``TrainConfig.bc_teacher``).

Before PPO's first update of a new run, :func:`clone_teacher`

1. plays the teacher (a heuristic, a planning reference or a policy of the user's own, as
   ``experiments/evaluate.py`` names them) for ``bc_episodes`` episodes of the training env (the run's env
   options and reward) on training seeds of the run: episode ``k`` on
   :func:`~fv_sb3.env.layout.train_episode_seed` ``(seed, TEACHER_COPY, k)``, a copy index the run's own env
   copies do not reach, so never a held-out seed and never one of PPO's episodes;
2. records, at every step, each drone's observation as the learner sees it (the CTDE slot: local features,
   agent one-hot, global state), the teacher's action, whether the action dispatched a chunk
   (:func:`fv_sb3.evaluation.planner.must_decide`; elsewhere the env ignores it) and the discounted return of
   the slot's reward from that step (``gamma``, team or own reward as the run trains);
3. fits the actor by cross-entropy on the dispatching steps: the policy's own distribution's log-probability
   of the teacher's action, ``bc_epochs`` passes in minibatches of ``batch_size`` with Adam at ``bc_lr``;
4. with ``bc_value``, fits the critic to the returns over every step (in the normalised units of a
   ``normalize_value`` critic, whose running statistics first take the teacher's returns), so that PPO's
   first advantages come from a critic of the cloned behaviour rather than of a random one;
5. writes ``imitation.json`` (the settings, the teacher's env steps and KPIs, the cloning's agreement and
   losses, the cloned actor's held-out KPIs) and ``bc_model.zip`` (the model after cloning, before PPO).

Everything is drawn from the run's seed (the teacher's episodes, the minibatch order; torch's global
generator is not used), so a seed gives the same weights. A resumed run never clones again: the cloning
is done before the first checkpoint, which holds its result.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch.nn import functional as F

from fv_sb3.env import parallel_env
from fv_sb3.env.layout import ACTIONS, GLOBAL_EXTRA_DIM, train_episode_seed
from fv_sb3.evaluation.heuristics import HEURISTICS, make_policy
from fv_sb3.evaluation.planner import PLANNERS, make_planner, must_decide
from fv_sb3.evaluation.policy_spec import is_policy_spec, load_policy_spec
from fv_sb3.inputs import read_yaml
from fv_sb3.io import atomic_path, atomic_write_text

__all__ = [
    "BC_DEFAULTS", "BC_METHODS", "BC_MODEL", "IMITATION_JSON", "TEACHER_COPY", "Demonstrations", "clone",
    "clone_teacher", "collect", "imitation_block", "imitation_record", "make_teacher", "teacher_problem",
]

BC_DEFAULTS: dict[str, Any] = {"bc_episodes": 20, "bc_epochs": 50, "bc_lr": 1e-3, "bc_value": True}
"""What the cloning options are when on and neither the command line nor the hyperparameter file sets them."""
BC_METHODS = ("mappo", "ippo", "cppo", "mappo_masked")
"""The methods whose actor can be cloned (feed-forward CTDE policies)."""
IMITATION_JSON = "imitation.json"
BC_MODEL = "bc_model.zip"
TEACHER_COPY = 999
"""The env copy index of the teacher's episodes in :func:`~fv_sb3.env.layout.train_episode_seed`."""
_SEED_TAG = 0x4243  # mixed into the minibatch generator's seed


def teacher_problem(teacher: Any, method: str) -> str | None:
    """Why ``teacher`` cannot be cloned into ``method``'s actor, or None (also None when ``teacher`` is None: off)."""
    if teacher is None:
        return None
    allowed = f"a heuristic ({', '.join(HEURISTICS)}), a planning reference ({', '.join(PLANNERS)}), package.module:Name"
    if not isinstance(teacher, str) or not (teacher in HEURISTICS or teacher in PLANNERS or is_policy_spec(teacher)):
        return f"bc_teacher={teacher!r} is not allowed; allowed: {allowed}, or None (no cloning)"
    if method not in BC_METHODS:
        return (f"bc_teacher={teacher!r} with method={method!r} is not allowed; cloning works for the methods "
                f"{', '.join(BC_METHODS)} (feed-forward CTDE actors)")
    return None


def make_teacher(teacher: str, seed: int | None = None) -> Any:
    """The policy named ``teacher`` (a heuristic, a planning reference at its default settings, or a policy spec).

    :raises ValueError: a spec that does not give a policy (:class:`~fv_sb3.evaluation.policy_spec.PolicySpecError`)
    """
    if teacher in HEURISTICS:
        return make_policy(teacher, seed=seed)
    if teacher in PLANNERS:
        return make_planner(teacher)
    return load_policy_spec(teacher, option="bc_teacher").build()


def imitation_block(file: str | Path | None) -> dict[str, Any]:
    """The ``imitation:`` block of a hyperparameter YAML (keys of :data:`BC_DEFAULTS` and ``bc_teacher``), ``{}``
    if absent.

    :raises ValueError: the block is not a mapping or names another key
    """
    if file is None:
        return {}
    data = read_yaml(file, "hyperparameter file") or {}
    block = (data.get("imitation") if isinstance(data, Mapping) else None) or {}
    keys = ("bc_teacher", *BC_DEFAULTS)
    if not isinstance(block, Mapping) or any(k not in keys for k in block):
        raise ValueError(f"hyperparameter file {file}: 'imitation:' must be a mapping of {', '.join(keys)} -> value")
    return dict(block)


@dataclass
class Demonstrations:
    """The teacher's episodes as the learner sees them: one row per drone-step."""

    obs: np.ndarray
    """the slot observations (CTDE layout), float32 (M, obs_dim)"""
    actions: np.ndarray
    """the teacher's actions (M,)"""
    decides: np.ndarray
    """whether the action dispatched a chunk (M,) bool"""
    returns: np.ndarray
    """the discounted return of the slot's reward from that step on (M,)"""
    env_steps: int
    episodes: list[dict[str, Any]]
    """the env's episode KPIs of each teacher episode"""


def _slot_rows(state: np.ndarray, n: int) -> np.ndarray:
    """The CTDE slot observations ``local | one-hot | global state`` of every drone, from the global state."""
    d = (state.shape[0] - GLOBAL_EXTRA_DIM) // n
    rows = np.empty((n, d + n + state.shape[0]), dtype=np.float32)
    rows[:, :d] = state[: d * n].reshape(n, d)
    rows[:, d : d + n] = np.eye(n, dtype=np.float32)
    rows[:, d + n :] = state
    return rows


def collect(teacher: str, scenario: str, env_overrides: Mapping[str, Any], seed: int, episodes: int,
            reward_mode: str = "team", gamma: float = 0.99) -> Demonstrations:
    """Play ``teacher`` for ``episodes`` episodes on the run ``seed``'s teacher seeds (module docstring)."""
    first = train_episode_seed(seed, TEACHER_COPY, 0)
    policy = make_teacher(teacher, seed=first)
    env = parallel_env(scenario=scenario, obs_layout=getattr(policy, "obs_layout", "local"),
                       **{k: v for k, v in env_overrides.items() if k != "obs_layout"})
    obs_rows, acts, decides, returns, kpis, steps = [], [], [], [], [], 0
    try:
        for k in range(episodes):
            episode_seed = train_episode_seed(seed, TEACHER_COPY, k)
            observations, _ = env.reset(seed=episode_seed)
            policy.reset(env, seed=episode_seed)
            agents = list(env.possible_agents)
            rewards: list[np.ndarray] = []
            while env.agents:
                obs_rows.append(_slot_rows(env.state(), len(agents)))
                decides.append([must_decide(env, i) for i in range(len(agents))])
                chosen = policy.act(observations)
                acts.append([int(chosen[a]) for a in agents])
                observations, rew, _, _, infos = env.step(chosen)
                r = np.array([float(rew[a]) for a in agents])
                rewards.append(np.full(len(agents), r.sum()) if reward_mode == "team" else r)
                steps += 1
            kpis.append(next(i["episode"] for i in infos.values() if "episode" in i))
            g, back = np.zeros(len(agents)), []
            for r in reversed(rewards):
                g = r + gamma * g
                back.append(g)
            returns += back[::-1]
    finally:
        env.close()
    return Demonstrations(np.concatenate(obs_rows), np.concatenate(acts).astype(np.int64),
                          np.concatenate(decides).astype(bool), np.concatenate(returns).astype(np.float32), steps, kpis)


def _batches(rng: np.random.Generator, rows: np.ndarray, size: int) -> list[np.ndarray]:
    perm = rows[rng.permutation(len(rows))]
    return [perm[i : i + size] for i in range(0, len(perm), size)]


def _fit(policy: Any, params: list[th.Tensor], lr: float, passes: int, batches: Callable[[], list[np.ndarray]],
         loss_of: Callable[[np.ndarray], th.Tensor]) -> None:
    opt = th.optim.Adam(params, lr=lr)
    for _ in range(passes):
        for idx in batches():
            loss = loss_of(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    for p in policy.parameters():  # the run's optimizer starts as it would have: no gradient left behind
        p.grad = None


def clone(policy: Any, demos: Demonstrations, epochs: int, lr: float, batch_size: int, value: bool, seed: int) -> dict[str, Any]:
    """Fit ``policy``'s actor (and with ``value`` its critic) to ``demos`` (module docstring, steps 3-4).

    :return: ``samples`` (dispatching steps), ``accuracy`` (% of them where the actor's most likely action is the
        teacher's), ``loss`` (mean cross-entropy), ``entropy`` (mean of the actor's distribution) over them, before
        and after; with ``value``, ``value_loss`` (mean squared error in the critic's units) before and after
    """
    groups = {g.get("name"): g["params"] for g in policy.optimizer.param_groups}
    rng = np.random.default_rng([_SEED_TAG, int(seed)])
    x, a = th.as_tensor(demos.obs), th.as_tensor(demos.actions)
    dec = np.flatnonzero(demos.decides)
    if not len(dec):
        raise ValueError("the teacher's episodes hold no decision to clone (no drone ever had a chunk to dispatch)")
    returns = demos.returns.astype(np.float64)
    if value and getattr(policy, "normalize_value", False):
        policy.update_value_norm(returns)
        target = th.as_tensor(policy.normalize_returns(returns))
    else:
        target = th.as_tensor(returns.astype(np.float32))

    def actor_loss(idx: np.ndarray) -> th.Tensor:
        return -policy.evaluate_actions(x[idx], a[idx])[1].mean()

    def value_loss(idx: np.ndarray) -> th.Tensor:
        return F.mse_loss(policy.evaluate_actions(x[idx], a[idx])[0].flatten(), target[idx])

    before = _agreement(policy, x[dec], a[dec])
    v_before = _value_error(policy, x, a, target) if value else None
    _fit(policy, list(groups["actor"]), lr, epochs, lambda: _batches(rng, dec, batch_size), actor_loss)
    if value:
        _fit(policy, list(groups["critic"]), lr, epochs, lambda: _batches(rng, np.arange(len(x)), batch_size), value_loss)
    out = {"samples": int(len(dec)), "rows": int(len(x)), "before": before, "after": _agreement(policy, x[dec], a[dec])}
    if value:
        out["before"]["value_loss"], out["after"]["value_loss"] = v_before, _value_error(policy, x, a, target)
    return out


@th.no_grad()
def _agreement(policy: Any, x: th.Tensor, a: th.Tensor) -> dict[str, Any]:
    dist = policy.get_distribution(x).distribution
    return {"accuracy": 100.0 * float((dist.probs.argmax(-1) == a).double().mean()),
            "loss": float(-dist.log_prob(a).mean()), "entropy": float(dist.entropy().mean())}


@th.no_grad()
def _value_error(policy: Any, x: th.Tensor, a: th.Tensor, target: th.Tensor) -> float:
    return float(F.mse_loss(policy.evaluate_actions(x, a)[0].flatten(), target))


def clone_teacher(model: Any, cfg: Any, batch_size: int, gamma: float,
                  evaluate: Callable[[Any], dict[str, Any]] | None = None) -> dict[str, Any]:
    """Clone ``cfg.bc_teacher`` into ``model``'s policy (a :class:`~fv_sb3.training.session.TrainConfig` run, resolved)
    and write ``imitation.json`` and ``bc_model.zip`` in its run folder.

    :param evaluate: the held-out evaluation of a model (its KPIs, ``per_episode`` kept), for the cloned actor
    :return: what ``imitation.json`` holds
    """
    t0 = time.perf_counter()
    demos = collect(str(cfg.bc_teacher), cfg.scenario, cfg.env_overrides, cfg.seed, int(cfg.bc_episodes),
                    str(cfg.reward_mode), gamma)
    collect_s = time.perf_counter() - t0
    fit = clone(model.policy, demos, int(cfg.bc_epochs), float(cfg.bc_lr), batch_size, bool(cfg.bc_value), cfg.seed)
    shares = np.bincount(demos.actions[demos.decides], minlength=len(ACTIONS)) / max(1, int(demos.decides.sum()))
    record: dict[str, Any] = {
        "teacher": cfg.bc_teacher, "episodes": int(cfg.bc_episodes), "epochs": int(cfg.bc_epochs), "lr": float(cfg.bc_lr),
        "value": bool(cfg.bc_value), "batch_size": batch_size, "gamma": gamma,
        "episode_seeds": [train_episode_seed(cfg.seed, TEACHER_COPY, k) for k in (0, int(cfg.bc_episodes) - 1)],
        "teacher_env_steps": demos.env_steps,
        "teacher_kpis": {k: float(np.mean([e[k] for e in demos.episodes]))
                         for k in ("completion_rate", "on_time_rate", "battery_usage", "episode_reward")},
        "teacher_decisions": dict(zip(ACTIONS, (100.0 * shares).tolist())),
        **fit, "collect_s": collect_s, "fit_s": time.perf_counter() - t0 - collect_s,
    }
    run_dir = Path(str(cfg.run_dir))
    with atomic_path(run_dir / BC_MODEL) as tmp:
        model.save(tmp)
    if evaluate is not None:
        record["held_out"] = evaluate(model)
    atomic_write_text(run_dir / IMITATION_JSON, json.dumps(record, indent=2) + "\n")
    return record


def imitation_record(run_dir: str | Path) -> dict[str, Any] | None:
    """``imitation.json`` of a run folder without the cloned actor's per-episode values, None if it has none."""
    path = Path(run_dir) / IMITATION_JSON
    if not path.is_file():
        return None
    record = json.loads(path.read_text(encoding="utf-8"))
    if isinstance(record.get("held_out"), dict):
        record["held_out"] = {k: v for k, v in record["held_out"].items() if k != "per_episode"}
    return record

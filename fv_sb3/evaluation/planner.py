"""Planning references: policies that plan on copies of the simulator (``docs/results.md#planning-references``).

Two policies follow the evaluation protocol of :mod:`fv_sb3.evaluation.heuristics` (``obs_layout``,
``reset(env, seed)``, ``act(observations)``), but read the env they are reset with, not only the observations:

- ``planner``: at each step, each drone that must decide (a chunk at the head of its queue at the next
  step) tries each action on copies of the env (:func:`fv_sb3.env.snapshot.clone`) and plays ``horizon``
  steps with the base policy (MMDE) for every drone; the drones decide one after another (multi-agent
  rollout: drone ``i``'s choice is fixed before drone ``i + 1`` plans; a drone keeps the base policy's
  action unless another scores strictly higher). The copies draw the future afresh
  (:func:`fv_sb3.env.snapshot.resample_future`: the links and edge refusals of the coming steps) from a
  generator of the planner's own, seeded from the episode seed, so a decision is reproducible from a seed;
  every action of one decision is scored on the same ``samples`` draws (common random numbers).
- ``oracle``: the same, but the copies keep the episode's own generator: they meet the links and edge
  refusals the episode will meet. It knows the future.

Both know the chunk schedule drawn at reset (sizes, arrivals and deadlines of every chunk) and the
simulator's rules; they differ only by the draws of the links and of the edge's refusals.

**Objective** of a rollout (:data:`OBJECTIVES`): ``reward``, the team's Table II reward summed over the
horizon; ``kpi``, the chunks completed over the horizon in points of the episode's chunks (completion %)
minus ``weight`` times the battery used over the horizon in points of the fleet's battery (battery
usage %): ``weight`` trades completion against battery, a sweep of it gives the planning front.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fv_sb3.env.fieldvision import FieldVisionEnv
from fv_sb3.env.snapshot import clone, resample_future
from fv_sb3.evaluation.heuristics import HEURISTICS, MMDEPolicy, make_policy

__all__ = ["OBJECTIVES", "PLANNERS", "PlannerPolicy", "PlannerSettings", "make_planner", "must_decide"]

PLANNERS: tuple[str, ...] = ("planner", "oracle")
"""Names of the planning references, in table order."""
OBJECTIVES: tuple[str, ...] = ("kpi", "reward")
"""What a rollout scores (see the module docstring)."""
_SEED_TAG = 0x504C414E  # mixed into the planner's generator seed, so it never equals the env's own stream


@dataclass(frozen=True)
class PlannerSettings:
    """The settings of a planning reference (recorded in every result it makes)."""

    horizon: int = 20
    """steps each rollout plays (the decision's step included)"""
    objective: str = "kpi"
    """what a rollout scores: kpi (completion points minus weight x battery points) or reward (Table II)"""
    weight: float = 0.5
    """kpi objective: battery points one completion point is worth"""
    samples: int = 1
    """planner: draws of the future per decision (every action scored on the same draws); the oracle uses one"""
    base: str = "mmde"
    """base policy of the rollouts: a heuristic of fv_sb3.evaluation.heuristics.HEURISTICS"""

    def problem(self) -> str | None:
        """What is wrong with these settings, or None."""
        if not isinstance(self.horizon, int) or self.horizon < 1:
            return f"horizon {self.horizon!r} is not allowed; allowed: an integer >= 1"
        if self.objective not in OBJECTIVES:
            return f"objective {self.objective!r} is not allowed; allowed: {', '.join(OBJECTIVES)}"
        if not np.isfinite(self.weight) or self.weight < 0:
            return f"weight {self.weight!r} is not allowed; allowed: a number >= 0"
        if not isinstance(self.samples, int) or self.samples < 1:
            return f"samples {self.samples!r} is not allowed; allowed: an integer >= 1"
        if self.base not in HEURISTICS:
            return f"base {self.base!r} is not allowed; allowed: {', '.join(HEURISTICS)}"
        return None


def _fork_policy(policy: Any) -> Any:
    """A copy of the base policy in its current state (MMDE: its bandwidth histories)."""
    if isinstance(policy, MMDEPolicy):
        new = copy.copy(policy)
        new.history = {a: deque(h, maxlen=h.maxlen) for a, h in policy.history.items()}
        return new
    return copy.deepcopy(policy)


class PlannerPolicy:
    """A planning reference (module docstring): ``planner`` (``oracle=False``) or ``oracle``.

    :attr:`stats` holds its cost since it was built, over every episode: ``decisions`` (drone decisions
    planned), ``rollouts``, ``sim_steps`` (env steps simulated) and ``plan_s`` (seconds spent planning);
    :meth:`record` adds the settings and the cost per decision.

    :param name: the row's name in tables.
    :param oracle: copies keep the episode's generator (knows the future) instead of fresh draws.
    :param settings: horizon, objective, weight, samples, base policy.
    """

    obs_layout = "local"

    def __init__(self, name: str = "planner", oracle: bool = False, settings: PlannerSettings | None = None) -> None:
        self.name = name
        self.oracle = oracle
        self.settings = settings or PlannerSettings()
        problem = self.settings.problem()
        if problem:
            raise ValueError(f"planner settings: {problem}")
        self.env: FieldVisionEnv | None = None
        self.base: Any = None
        self.rng = np.random.default_rng()
        self.stats = {"decisions": 0, "rollouts": 0, "sim_steps": 0, "plan_s": 0.0}

    def reset(self, env: Any, seed: int | None = None) -> None:
        if not isinstance(env, FieldVisionEnv):
            raise TypeError(f"{self.name} plans on copies of a FieldVisionEnv; got a {type(env).__name__} "
                            "(a mixture is not supported: evaluate it on one preset)")
        self.env = env
        self.base = make_policy(self.settings.base, seed=seed)
        self.base.reset(env, seed=seed)
        self.rng = np.random.default_rng(None if seed is None else [_SEED_TAG, int(seed)])

    def record(self) -> dict[str, Any]:
        """The settings and the cost so far: :attr:`stats`, plus ``ms_per_decision`` and ``rollouts_per_decision``."""
        s = dict(self.stats)
        n = max(1, int(s["decisions"]))
        return {"method": self.name, "oracle": self.oracle, **dataclasses.asdict(self.settings), **s,
                "ms_per_decision": 1000.0 * float(s["plan_s"]) / n, "rollouts_per_decision": s["rollouts"] / n}

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        if self.env is None:
            raise RuntimeError(f"{self.name}.act() called before reset(env, seed)")
        base_acts = self.base.act(observations)  # also moves the base policy's state (MMDE's histories) on
        env = self.env
        agents = list(env.agents)
        acts = [int(base_acts[a]) for a in agents]
        deciders = [i for i in range(len(agents)) if must_decide(env, i)]
        if not deciders:
            return dict(zip(agents, acts))
        t0 = time.perf_counter()
        h = self.settings.horizon
        root = clone(env, horizon=h, generator=self.oracle)
        n_draws = 1 if self.oracle else self.settings.samples
        seeds = [int(s) for s in self.rng.integers(0, 2**63, size=n_draws)]
        cache: dict[tuple[int, ...], float] = {}
        for i in deciders:
            base_a = acts[i]
            scores = {}
            for a in (base_a, *(x for x in range(3) if x != base_a)):
                trial = acts.copy()
                trial[i] = a
                key = tuple(trial)
                if key not in cache:
                    cache[key] = sum(self._rollout(root, trial, s) for s in seeds) / n_draws
                scores[a] = cache[key]
            best = max(scores, key=lambda a: scores[a])
            if scores[best] > scores[base_a] + 1e-9:
                acts[i] = best
        self.stats["decisions"] += len(deciders)
        self.stats["plan_s"] += time.perf_counter() - t0
        return dict(zip(agents, acts))

    def _rollout(self, root: FieldVisionEnv, first: list[int], seed: int) -> float:
        """The objective of playing ``first`` then the base policy on a copy of ``root`` for the horizon."""
        st = self.settings
        env = clone(root, horizon=st.horizon, generator=True) if self.oracle else clone(root, horizon=st.horizon,
                                                                                         generator=False)
        if not self.oracle:
            resample_future(env, np.random.default_rng(seed), st.horizon)
        policy = _fork_policy(self.base)
        agents = list(env.agents)
        done0, battery0 = env._n_done, sum(env._battery)
        total = 0.0
        acts = first
        steps = 0
        while True:
            rows, rew, terminated, truncated, _ = env.step_lists(acts)
            total += sum(rew)
            steps += 1
            if terminated or truncated or steps >= st.horizon:
                break
            chosen = policy.act(dict(zip(agents, rows)))
            acts = [int(chosen[a]) for a in agents]
        self.stats["rollouts"] += 1
        self.stats["sim_steps"] += steps
        if st.objective == "reward":
            return total
        completion = 100.0 * (env._n_done - done0) / max(1, env._n_total)
        battery = 100.0 * (battery0 - sum(env._battery)) / env.n_drones
        return completion - st.weight * battery


def must_decide(env: FieldVisionEnv, i: int) -> bool:
    """Drone ``i`` has a chunk at the head of its queue at the next step's actions (queued, or arriving then): its
    action there dispatches a chunk (elsewhere the env ignores it)."""
    if env._queues[i]:
        return True
    pending = env._pending[i]
    return bool(pending) and pending[0].arrival_t <= env.t + 1


def make_planner(name: str, settings: PlannerSettings | None = None) -> PlannerPolicy:
    """Build the planning reference called ``name`` (one of :data:`PLANNERS`).

    :raises ValueError: an unknown name or invalid settings
    """
    if name not in PLANNERS:
        raise ValueError(f"unknown planning reference {name!r}; choose one of: {', '.join(PLANNERS)}")
    return PlannerPolicy(name, oracle=name == "oracle", settings=settings)

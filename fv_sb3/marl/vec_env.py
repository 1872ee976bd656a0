"""The SB3 ``VecEnv`` of FieldVision: parameter sharing, one slot per drone.

:func:`make_vec_env` builds it for any scenario and env options. ``n_envs`` copies of the PettingZoo
``ParallelEnv`` each contribute N slots (one per drone, in ``possible_agents`` order), so SB3 sees
``n_envs * N`` environments and counts one *agent-step* per slot-step: one simulator step of all
copies is ``n_envs * N`` SB3 timesteps.

Slot observation (``obs_layout="ctde"``)::

    local (16) | agent one-hot (N) | global state (16 N + 7)

Slot reward: ``reward_mode="team"`` gives every drone of a copy the team reward (the sum of the
drones' rewards, the paper's shared reward of eq. 3); ``"own"`` gives each drone its own reward.

Slot ``info`` (a fresh dict every step; the env's dicts are never modified): the env's per-drone
info (``reward``, ``completed``, ``latencies``, ``failed_transfers``, ``action_mask``), plus
``team_reward`` and ``agent_index``; on the last step of an episode ``kpi`` (the env's episode KPI
dict, moved from ``episode`` because :class:`~stable_baselines3.common.vec_env.VecMonitor` writes its
own ``episode``), ``terminal_observation`` and ``TimeLimit.truncated`` (True when the episode hit
``max_steps`` without terminating, so PPO bootstraps there). The env's ``action_mask`` of the current
observation is served by ``env_method("action_masks")`` for MaskablePPO.

Seeds. Training episode ``k`` of copy ``j`` in a run with seed ``s`` resets on
:func:`train_episode_seed` ``(s, j, k) = 1_000_000_000 * (s + 1) + 1_000_000 * j + k``: every copy
and every episode gets its own seed, all >= 1e9. Held-out evaluation of learned methods uses seeds
``EVAL_SEED_BASE + i`` and the heuristics' protocol ``HEURISTIC_SEED_BASE + i`` (:mod:`fv_sb3.env.layout`), both below 1e9, so
evaluation never replays a training episode.

Two backends give the same slots, observations, rewards, dones, time-limit flags, terminal
observations and episode seeds over whole runs, so a run learns bit for bit the same parameters on
either (``tests/test_vec_env.py`` checks it for MAPPO over several episode ends):

- ``"native"`` (default): a thin loop over the copies, written for this env (less overhead
  per step than SuperSuit: ``docs/performance.md``, ``benchmarks/train_throughput.py``).
- ``"supersuit"``: SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` (in-process,
  gymnasium base class) adapted to SB3 (its Gymnasium-style reset, agent-major slots, terminal observations and VecMonitor). Each copy
  is wrapped in
  :class:`TrainEpisodeSeeds` before SuperSuit, so its automatic resets (``reset(seed=None)``) take
  the next training episode seed, as the native backend's resets do. The infos differ in one way:
  on an episode's last step SuperSuit merges the next episode's reset info (its ``action_mask``)
  into the slot's info.

Exact resume. :func:`get_vec_env_state` / :func:`set_vec_env_state` save and restore everything a
VecEnv of either backend carries between two steps (each copy's full state, its random generator
included, the seed counters, the masks, ``VecMonitor``'s episode counters), so that a run continued
from a checkpoint steps through the same episodes as if it had never stopped.
"""

from __future__ import annotations

import copy as _copy
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import supersuit as ss
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor

from fv_sb3.env.fieldvision import FieldVisionEnv, parallel_env
from fv_sb3.env.layout import train_episode_seed
from fv_sb3.env.mixture import MixtureEnv
from fv_sb3.marl.hyperparams import REWARD_MODES

BACKENDS = ("native", "supersuit")


def default_env_fn(scenario: str, env_overrides: Mapping[str, Any] | None = None) -> Callable[[], Any]:
    """Factory of CTDE-layout FieldVision ParallelEnvs for ``scenario`` with ``env_overrides``."""
    overrides = dict(env_overrides or {})
    overrides.pop("obs_layout", None)

    def make():
        return parallel_env(scenario=scenario, obs_layout="ctde", **overrides)

    return make


def _env_state(env: Any) -> dict[str, Any]:
    """An env copy's attributes, its random generators included: a mixture's members' too."""
    if not isinstance(env, MixtureEnv):
        return env.__dict__
    return {**env.__dict__, "_envs": [m.__dict__ for m in env._envs]}


def _set_env_state(env: Any, attrs: Mapping[str, Any]) -> None:
    """Restore :func:`_env_state` into a copy built with the same options."""
    attrs = dict(attrs)
    if isinstance(env, MixtureEnv):
        for member, member_attrs in zip(env._envs, attrs.pop("_envs"), strict=True):
            member.__dict__.clear()
            member.__dict__.update(member_attrs)
        attrs["_envs"] = env._envs
    env.__dict__.clear()
    env.__dict__.update(attrs)


def _slot_info(info: Mapping[str, Any], k: int, team: float, copy: bool = True) -> dict[str, Any]:
    """A slot's info: the drone's, ``episode`` renamed ``kpi``, with the team reward and the drone's index.

    :param copy: False where nothing else holds ``info`` (FieldVision's fresh dicts): changed in place
    """
    d: dict[str, Any] = dict(info) if copy else info  # type: ignore[assignment]
    if "episode" in d:
        d["kpi"] = d.pop("episode")
    d["team_reward"] = team
    d["agent_index"] = k
    return d


class FieldVisionVecEnv(VecEnv):
    """``n_envs`` copies of a PettingZoo ParallelEnv as ``n_envs * N`` SB3 slots (native backend).

    :param env_fn: builds one ParallelEnv (CTDE layout); called once per copy
    :param n_envs: number of copies
    :param reward_mode: ``team`` or ``own``
    :param seed: run seed (can be changed by ``seed()``, as ``PPO(seed=...)`` does)
    """

    def __init__(self, env_fn: Callable[[], Any], n_envs: int, reward_mode: str = "team", seed: int = 0) -> None:
        self.envs: list[Any] = []
        try:
            for _ in range(n_envs):
                self.envs.append(env_fn())
        except BaseException:
            self.close()
            raise
        env0 = self.envs[0]
        self.agents = list(env0.possible_agents)
        self.n_agents = len(self.agents)
        self.n_copies = n_envs
        self.reward_mode = reward_mode
        obs_space = env0.observation_space(self.agents[0])
        act_space = env0.action_space(self.agents[0])
        for a in self.agents:
            if env0.observation_space(a).shape != obs_space.shape or env0.action_space(a) != act_space:
                raise ValueError(f"agent {a} has other spaces than {self.agents[0]}: parameter sharing needs equal spaces")
        super().__init__(n_envs * self.n_agents, obs_space, act_space)
        self.run_seed = int(seed)
        self._episode_index = np.zeros(n_envs, dtype=np.int64)
        self._obs = np.zeros((self.num_envs, *obs_space.shape), dtype=np.float32)
        self._rews = np.zeros(self.num_envs, dtype=np.float32)
        self._dones = np.zeros(self.num_envs, dtype=bool)
        n_act = act_space.n if isinstance(act_space, spaces.Discrete) else 1
        self._masks = np.ones((self.num_envs, n_act), dtype=bool)
        self._stale_masks: dict[int, list[Any]] = {}
        """copy -> its slots' masks from the last step, not yet written to ``_masks`` (few learners ask)"""
        self.use_step_lists = True
        """step FieldVision copies through ``FieldVisionEnv.step_lists`` (the same arrays and infos without the
        ParallelEnv API's dicts; False: through ``step``, for comparison)"""
        self._fresh_infos = all(type(e) is FieldVisionEnv for e in self.envs)
        """FieldVision returns new info dicts at every step: they become the slots' infos without a copy"""
        self._actions: np.ndarray | None = None

    # ---- seeding ----------------------------------------------------------------------------------

    def seed(self, seed: int | None = None):  # type: ignore[override]
        """Set the run seed; the next ``reset()`` restarts every copy's seed sequence from it."""
        if seed is not None:
            self.run_seed = int(seed)
        self._episode_index[:] = 0
        return [train_episode_seed(self.run_seed, j, 0) for j in range(self.n_copies)]

    def _reset_copy(self, j: int) -> None:
        env = self.envs[j]
        s = train_episode_seed(self.run_seed, j, int(self._episode_index[j]))
        self._episode_index[j] += 1
        obs, infos = env.reset(seed=s)
        base = j * self.n_agents
        for k, a in enumerate(self.agents):
            self._obs[base + k] = obs[a]
            m = infos.get(a, {}).get("action_mask")
            self._masks[base + k] = True if m is None else np.asarray(m, dtype=bool)
        self.reset_infos[base : base + self.n_agents] = [
            _slot_info(infos.get(a, {}), k, 0.0) for k, a in enumerate(self.agents)
        ]

    def reset(self) -> np.ndarray:
        self._episode_index[:] = 0
        self._stale_masks.clear()
        for j in range(self.n_copies):
            self._reset_copy(j)
        return self._obs.copy()

    # ---- stepping ---------------------------------------------------------------------------------

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self):
        assert self._actions is not None, "step_async must be called before step_wait"
        acts = self._actions.tolist()
        n = self.n_agents
        infos_out: list[dict[str, Any]] = []
        team_mode = self.reward_mode == "team"
        copy = not self._fresh_infos
        step_copy = self._step_copy_lists if self._fresh_infos and self.use_step_lists else self._step_copy
        for j, env in enumerate(self.envs):
            base = j * n
            rows, own, done, time_limits, slots = step_copy(env, acts[base : base + n])
            team = float(sum(own))
            self._rews[base : base + n] = team if team_mode else own
            slots = [_slot_info(d, k, team, copy) for k, d in enumerate(slots)]
            if done:
                self._stale_masks.pop(j, None)  # the reset below writes the copy's masks
                for d, row, limit in zip(slots, rows, time_limits):
                    d["terminal_observation"] = np.asarray(row, dtype=np.float32)
                    d["TimeLimit.truncated"] = limit
            else:
                self._obs[base : base + n] = rows
                self._stale_masks[j] = [d.get("action_mask") for d in slots]  # written when asked for
            infos_out += slots
            self._dones[base : base + n] = done
            if done:
                self._reset_copy(j)
        return self._obs.copy(), self._rews.copy(), self._dones.copy(), infos_out

    def _step_copy(self, env, acts: list[Any]):
        """One copy's step through the ParallelEnv API: its observations, rewards, whether it ended, each
        slot's time-limit flag and its infos (the env's own dicts), in agent order."""
        agents = self.agents
        obs, rews, terms, truncs, infos = env.step(dict(zip(agents, acts)))
        slots = [infos.get(a, {}) for a in agents]
        time_limits = [bool(truncs[a]) and not bool(terms[a]) for a in agents]
        return [obs[a] for a in agents], [float(rews[a]) for a in agents], all(terms[a] or truncs[a] for a in agents), \
            time_limits, slots

    def _step_copy_lists(self, env, acts: list[Any]):
        """:meth:`_step_copy` through ``FieldVisionEnv.step_lists``: the same, without the dicts (all of a
        copy's drones end their episode together)."""
        rows, own, terminated, truncated, slots = env.step_lists(acts)
        return rows, own, terminated or truncated, [truncated and not terminated] * len(own), slots

    # ---- exact resume -------------------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        """What this VecEnv carries between two steps: each copy's attributes (its random generator
        included; pickling a copy itself would drop it, see ``FieldVisionEnv.__getstate__``), the seed
        counters, the current observations, masks and reset infos. To pickle right away: the copies'
        attribute dicts are the live ones."""
        return {
            "copies": [_env_state(env) for env in self.envs],
            "run_seed": self.run_seed,
            "episode_index": self._episode_index.copy(),
            "obs": self._obs.copy() if hasattr(self, "_obs") else None,
            "masks": self._masks.copy(),
            "stale_masks": {j: list(m) for j, m in self._stale_masks.items()},
            "reset_infos": _copy.deepcopy(self.reset_infos),
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`get_state` (unpickled) into this VecEnv, built with the same options."""
        copies = state["copies"]
        if len(copies) != len(self.envs):
            raise ValueError(f"the saved VecEnv state has {len(copies)} env copies, this VecEnv {len(self.envs)}: "
                             "resume with the run's n_envs")
        for env, attrs in zip(self.envs, copies):
            _set_env_state(env, attrs)
        self.run_seed = int(state["run_seed"])
        self._set_episode_index(state["episode_index"])
        if state.get("obs") is not None:
            self._obs[:] = state["obs"]
        self._masks[:] = state["masks"]
        self._stale_masks = {int(j): list(m) for j, m in state["stale_masks"].items()}
        self.reset_infos = list(state["reset_infos"])

    def _set_episode_index(self, index: Any) -> None:
        self._episode_index[:] = index

    # ---- masks, attributes ------------------------------------------------------------------------

    def _write_masks(self) -> None:
        for j, masks in self._stale_masks.items():
            for i, m in enumerate(masks, j * self.n_agents):
                if m is not None:
                    self._masks[i] = m
        self._stale_masks.clear()

    def action_masks(self) -> np.ndarray:
        """Mask of the current observation of every slot (True: the action may succeed)."""
        self._write_masks()
        return self._masks.copy()

    def close(self) -> None:
        for env in self.envs:
            try:
                env.close()
            except Exception:  # noqa: BLE001 - closing is best effort
                pass

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks" or hasattr(self.envs[0], attr_name)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.envs[i // self.n_agents], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for j in sorted({i // self.n_agents for i in self._indices(indices)}):
            setattr(self.envs[j], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = self._indices(indices)
        if method_name == "action_masks":
            self._write_masks()
            return list(self._masks[idx])
        return [getattr(self.envs[i // self.n_agents], method_name)(*method_args, **method_kwargs) for i in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self):
        return [None for _ in range(self.num_envs)]


class TrainEpisodeSeeds(BaseParallelWrapper):
    """A ParallelEnv whose resets without a seed take the run's next training episode seed.

    ``reset(seed=None)`` resets on :func:`train_episode_seed` ``(run_seed, copy, next_episode)`` and
    counts the episode; ``reset(seed=s)`` resets on ``s``. SuperSuit resets a copy without a seed
    when its episode ends; with this wrapper in between, every episode of every copy is seeded as
    the native backend seeds it.

    :param env: the ParallelEnv
    :param run_seed: the run's seed
    :param copy: this copy's index
    """

    def __init__(self, env: Any, run_seed: int = 0, copy: int = 0) -> None:
        super().__init__(env)
        self.run_seed = int(run_seed)
        self.copy = int(copy)
        self.next_episode = 0
        self.last_rewards: list[float] = []
        """the drones' rewards of the last step, as the env returned them (SuperSuit keeps float32 copies)"""

    @property
    def metadata(self) -> dict[str, Any]:  # type: ignore[override]
        return self.env.metadata

    def reset(self, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
        if seed is None:
            seed = train_episode_seed(self.run_seed, self.copy, self.next_episode)
            self.next_episode += 1
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):  # type: ignore[override]
        out = self.env.step(actions)
        self.last_rewards = [float(out[1].get(a, 0.0)) for a in self.env.possible_agents]
        return out


class SuperSuitVecEnv(FieldVisionVecEnv):
    """The same slots through SuperSuit's vector env (``backend="supersuit"``)."""

    def __init__(self, env_fn: Callable[[], Any], n_envs: int, reward_mode: str = "team", seed: int = 0) -> None:
        par = TrainEpisodeSeeds(env_fn(), seed)
        try:
            markov = ss.pettingzoo_env_to_vec_env_v1(par)
            self.concat = ss.concat_vec_envs_v1(markov, n_envs, num_cpus=0, base_class="gymnasium")
        except BaseException:
            par.close()
            raise
        self.wrappers: list[TrainEpisodeSeeds] = [ve.par_env for ve in self.concat.vec_envs]
        for j, w in enumerate(self.wrappers):  # SuperSuit made the copies with cloudpickle: number them
            w.copy = j
        self.envs = [w.env for w in self.wrappers]
        self.agents = list(par.possible_agents)
        self.n_agents = len(self.agents)
        self.n_copies = n_envs
        self.reward_mode = reward_mode
        VecEnv.__init__(self, self.concat.num_envs, self.concat.observation_space, self.concat.action_space)
        self.run_seed = int(seed)
        self._masks = np.ones((self.num_envs, self.action_space.n), dtype=bool)
        self._stale_masks = {}  # unused: this backend writes the masks at every step
        self._actions = None

    @property
    def _episode_index(self) -> np.ndarray:  # type: ignore[override]
        return np.array([w.next_episode for w in self.wrappers], dtype=np.int64)

    def seed(self, seed: int | None = None):  # type: ignore[override]
        if seed is not None:
            self.run_seed = int(seed)
        for w in self.wrappers:
            w.run_seed, w.next_episode = self.run_seed, 0
        return [train_episode_seed(self.run_seed, j, 0) for j in range(self.n_copies)]

    def reset(self) -> np.ndarray:
        obs_list, infos = [], []
        for w, ve in zip(self.wrappers, self.concat.vec_envs):
            w.run_seed, w.next_episode = self.run_seed, 0
            o, inf = ve.reset()  # each copy on its own first training seed (ConcatVecEnv would use seed + i)
            obs_list.append(o)
            infos.extend(inf)
        for i, inf in enumerate(infos):
            m = inf.get("action_mask")
            self._masks[i] = True if m is None else np.asarray(m, dtype=bool)
        self.reset_infos = [_slot_info(inf, i % self.n_agents, 0.0) for i, inf in enumerate(infos)]
        return np.asarray(self.concat.concat_obs(obs_list), dtype=np.float32)

    def step_wait(self):
        obs, rews, terms, truncs, infos = self.concat.step(self._actions)
        n = self.n_agents
        own = [r for w in self.wrappers for r in w.last_rewards]  # the env's floats, as the native backend sums them
        team = [float(sum(own[b : b + n])) for b in range(0, len(own), n)]
        terms = np.asarray(terms, dtype=bool)
        truncs = np.asarray(truncs, dtype=bool)
        dones = terms | truncs
        out = []
        for i, inf in enumerate(infos):
            d = _slot_info(inf, i % n, team[i // n])
            if dones[i]:
                d["TimeLimit.truncated"] = bool(truncs[i]) and not bool(terms[i])
            m = d.get("action_mask")  # after a reset SuperSuit merged the reset info in: the new mask
            if m is not None:
                self._masks[i] = np.asarray(m, dtype=bool)
            out.append(d)
        r = np.repeat(np.asarray(team, dtype=np.float32), n) if self.reward_mode == "team" else np.asarray(own, dtype=np.float32)
        return np.asarray(obs, dtype=np.float32), r, dones, out

    def close(self) -> None:
        self.concat.close()

    def _set_episode_index(self, index: Any) -> None:
        for w, k in zip(self.wrappers, index):
            w.run_seed, w.next_episode = self.run_seed, int(k)


def _unwrap(venv: VecEnv) -> tuple[FieldVisionVecEnv, VecMonitor | None]:
    monitor = None
    while isinstance(venv, VecEnvWrapper):
        if isinstance(venv, VecMonitor):
            monitor = venv
        venv = venv.venv
    if not isinstance(venv, FieldVisionVecEnv):
        raise TypeError(f"{type(venv).__name__} is not a FieldVision VecEnv (make_vec_env builds one)")
    return venv, monitor


def get_vec_env_state(venv: VecEnv) -> dict[str, Any]:
    """Everything ``venv`` (built by :func:`make_vec_env`) carries between two steps, to pickle.

    See :meth:`FieldVisionVecEnv.get_state`; ``VecMonitor``'s running episode returns, lengths and count
    come too (not its start time: episode ``t`` stays wall-clock time since this process's start).
    """
    inner, monitor = _unwrap(venv)
    state = {"vec_env": inner.get_state(), "backend": type(inner).__name__}
    if monitor is not None:
        state["monitor"] = {k: _copy.deepcopy(getattr(monitor, k)) for k in ("episode_returns", "episode_lengths", "episode_count")}
    return state


def set_vec_env_state(venv: VecEnv, state: Mapping[str, Any]) -> None:
    """Restore a state of :func:`get_vec_env_state` into a VecEnv built with the same options."""
    inner, monitor = _unwrap(venv)
    if state.get("backend") != type(inner).__name__:
        raise ValueError(f"the saved VecEnv state is of {state.get('backend')}, this VecEnv is {type(inner).__name__}: "
                         "resume with the run's backend")
    inner.set_state(state["vec_env"])
    if monitor is not None and "monitor" in state:
        for k, v in state["monitor"].items():
            setattr(monitor, k, _copy.deepcopy(v))


def make_vec_env(
    scenario: str = "network_aware",
    n_envs: int = 8,
    seed: int = 0,
    reward_mode: str = "team",
    env_overrides: Mapping[str, Any] | None = None,
    backend: str = "native",
    monitor: bool = True,
    env_fn: Callable[[], Any] | None = None,
) -> VecEnv:
    """Build the SB3 VecEnv of FieldVision (see the module docstring).

    :param scenario: env preset name
    :param n_envs: number of env copies (each gives N slots)
    :param seed: run seed; training episodes use :func:`train_episode_seed`
    :param reward_mode: ``team`` (sum of the drones' rewards) or ``own``
    :param env_overrides: env options overriding the preset (``n_drones=8``...)
    :param backend: ``native`` or ``supersuit``
    :param monitor: wrap in ``VecMonitor`` (episode statistics; one episode per slot)
    :param env_fn: factory of one ParallelEnv (CTDE layout); default from ``scenario`` and
        ``env_overrides`` (tests pass a mock)
    """
    if reward_mode not in REWARD_MODES:
        raise ValueError(f"reward_mode={reward_mode!r} is not allowed; allowed values: {', '.join(REWARD_MODES)}")
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} is not allowed; allowed values: {', '.join(BACKENDS)}")
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs={n_envs!r} must be an integer >= 1")
    train_episode_seed(seed, n_envs - 1, 0)  # validates seed and n_envs
    fn = env_fn or default_env_fn(scenario, env_overrides)
    cls = FieldVisionVecEnv if backend == "native" else SuperSuitVecEnv
    venv: VecEnv = cls(fn, n_envs, reward_mode=reward_mode, seed=seed)
    if monitor:
        venv = VecMonitor(venv)
    return venv


__all__ = [
    "BACKENDS", "FieldVisionVecEnv", "SuperSuitVecEnv", "TrainEpisodeSeeds", "default_env_fn",
    "get_vec_env_state", "make_vec_env", "set_vec_env_state",
]

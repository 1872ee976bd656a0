"""The FieldVision multi-drone offloading simulator as a PettingZoo ``ParallelEnv``."""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from fv_sb3.env.config import EnvConfig
from fv_sb3.env.dynamics import NEVER, Node, StepPhases
from fv_sb3.env.layout import (
    ACTIONS,
    BANDWIDTH_SCALE_MBPS,
    DRAIN_SCALE,
    LATENCY_SCALE_MS,
    LOCAL_OBS_DIM,
    N_ACTIONS,
    OBS_LAYOUTS,
    QUEUE_SCALE,
    SPEED_SCALE_MB,
    UPLOADS_SCALE,
    ctde_obs_dim,
    state_dim,
)
from fv_sb3.env.mixture import MixtureEnv
from fv_sb3.env.network import NetworkModel, NetworkTrace, make_network, survey_lanes, survey_positions
from fv_sb3.env.obs_options import extra_dim, extra_features
from fv_sb3.env.presets import make_config, mixture_members
from fv_sb3.env.render import FrameRenderer, FrameState, ansi_frame
from fv_sb3.env.tasks import schedule

__all__ = [
    "FieldVisionEnv", "UnknownAgentError", "link_block", "parallel_env",
]

# the count features are multiplied by these reciprocals, which equal the literals 0.1 exactly
_PER_QUEUED_CHUNK = 1.0 / QUEUE_SCALE
_PER_UPLOAD = 1.0 / UPLOADS_SCALE
_TRACE_BLOCK = 64  # steps of link states drawn at a time
_ACTION_INDEX = {0: 0, 1: 1, 2: 2}  # values equal to a valid action (ints, numpy ints, 1.0 ...), as int


class UnknownAgentError(KeyError, ValueError):
    """An agent name that is not one of the env's ``possible_agents``.

    A ``KeyError``, as a lookup of a missing name, and a ``ValueError``, as a bad argument, so either
    ``except`` clause catches it; its message is printed as is (no quotes around it)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def link_block(trace: NetworkTrace, link_overheads: bool) -> np.ndarray:
    """What the env reads of a block of link states, shape (steps, drones, 8): the observation's link
    features (bandwidth / 15, latency / 200 ms, connected, loss), then the upload goodput in MB per
    step: ``[..., 4 + g]`` what a drone's uploads to target ``g`` (0 edge, 1 cloud) move per step,
    ``[..., 6 + g]`` what an upload moves on its first step.

    The edge link is the drone's; the cloud path is the narrower of the drone's link and the
    ground-to-cloud link. With ``link_overheads`` (repair 5, ``docs/simulator.md#repairs``) the loss
    rate thins the goodput and the first step loses the round-trip time (drone latency, plus the cloud
    latency for the cloud)."""
    bw = trace.bandwidth
    out = np.empty(bw.shape + (8,))
    out[..., 0] = bw / BANDWIDTH_SCALE_MBPS
    out[..., 1] = trace.latency / LATENCY_SCALE_MS
    out[..., 2] = trace.connected
    out[..., 3] = trace.loss
    edge = bw / 8.0
    cloud = np.minimum(bw, trace.cloud_bandwidth[:, None]) / 8.0
    if not link_overheads:
        out[..., 4] = out[..., 6] = edge
        out[..., 5] = out[..., 7] = cloud
        return out
    keep = 1.0 - trace.loss
    out[..., 4] = edge = edge * keep
    out[..., 5] = cloud = cloud * keep
    out[..., 6] = edge * np.maximum(0.0, 1.0 - trace.latency / 1000.0)
    out[..., 7] = cloud * np.maximum(0.0, 1.0 - (trace.latency + trace.cloud_latency[:, None]) / 1000.0)
    return out


def _frozen_mask(bits: tuple[int, int, int]) -> np.ndarray:
    m = np.array(bits, dtype=np.int8)
    m.flags.writeable = False
    return m


def action_mask_bits(queued: bool, local_ok: bool, up: bool) -> tuple[int, int, int]:
    """The action mask of a drone (local, edge, cloud): the actions that dispatch its head chunk, and a way to wait.

    Local is allowed whenever the queue holds a chunk: it starts the chunk onboard when a slot and battery are
    free (``local_ok``), and otherwise keeps it queued, which is how a busy or drained drone waits. Edge and cloud
    are allowed when the link is up. With the link down on a drone that could start the chunk itself, edge is
    also allowed: it keeps the chunk queued, the only way to wait for the link there. An empty queue gives
    ``(1, 0, 0)``.
    """
    if not queued:
        return (1, 0, 0)
    return (1, int(up or local_ok), int(up))


# every possible action mask, shared read-only arrays indexed by (local_ok, up)
_MASKS = {(lo, up): _frozen_mask(action_mask_bits(True, bool(lo), bool(up))) for lo in (0, 1) for up in (0, 1)}
_MASK_EMPTY = _frozen_mask(action_mask_bits(False, True, True))


class FieldVisionEnv(StepPhases, ParallelEnv):
    """FieldVision: drones decide, chunk by chunk, where their video analysis runs.

    ## Description
    A swarm of drones flies fixed paths over a field. Each drone cuts its video into chunks that
    arrive in its queue; every step, each drone decides where the head of its queue runs: onboard,
    on the shared edge server (GPU at the ground station) or in the cloud, over its own noisy,
    time-varying wireless link (by default a sinusoid of bandwidth plus Gaussian noise; see Network
    Models). The model is described in ``docs/simulator.md``: the reference presets reproduce the
    authors' released simulator, the ``paper_*`` presets repair its flaws
    (``docs/simulator.md#repairs``). One step is one second (``docs/simulator.md#one-step``).

    ## Network Models
    ``network_model`` picks the drone links (``docs/simulator.md#network-models``); every model
    shares the ground-to-cloud link and "connected when bandwidth > ``connect_threshold_mbps``":

    * ``sinusoid`` (every reference and paper preset): ``baseline_mbps + amplitude_mbps sin(2 pi t /
      wavelength_steps + phase_i)`` plus ``N(0, noise_std_mbps)``; latency and loss grow as bandwidth falls.
    * ``markov`` (preset ``network_markov``): a Gilbert-Elliott channel per drone, good and bad regimes
      switching with ``markov_p_good_to_bad`` / ``markov_p_bad_to_good`` per step, the first drawn from
      the stationary law; bandwidth, latency and loss Gaussian per regime
      (``markov_{good,bad}_{bw,latency,loss}_{mean,std}[_mbps|_ms]``), clipped at 0 (loss to [0, 1]).
    * ``trace`` (preset ``network_trace``): replay of the CSV file ``network_trace`` (columns
      ``step,drone,bandwidth_mbps,latency_ms,loss``); drone ``i`` replays trace drone ``i mod D`` from a
      seeded random offset (:attr:`network` ``.offsets``), looping; a malformed file is refused with a
      ``ConfigError`` naming the file and line when the config is built.
    * ``pathloss`` (preset ``network_pathloss``): drones fly lawnmower lanes over their strip of the
      field (``field_width_m``, ``field_length_m``, ``survey_swath_m``, ``drone_speed_mps``,
      ``drone_altitude_m``); bandwidth is the Shannon rate over ``channel_bandwidth_mhz`` of the SNR
      ``tx_power_dbm - PL(d) - noise_dbm``, with ``PL(d) = pathloss_ref_db + 10 pathloss_exponent
      log10(d) + shadowing`` (``shadowing_std_db``, ``shadowing_decorrelation_m``) and ``d`` the distance to
      ``ground_station_xy_m``; latency ``pathloss_latency_base_ms`` plus propagation; loss logistic in
      the SNR (``pathloss_loss_mid_snr_db``, ``pathloss_loss_width_db``).

    Each draws only from the env's generator: same seed, same links.

    ## Agents
    ``MPD_0, MPD_1, LPD_0, LPD_1`` by default (``n_drones`` and ``drone_classes`` change it):
    high-capability drones (MPD: 20 MB/s, drain 0.005 per MB) and low-capability drones (LPD: 5 MB/s,
    drain 0.010 per MB), beside the shared edge server and cloud (``docs/simulator.md#entities``).
    ``possible_agents`` is fixed at construction; all agents end together. ``server_scaling`` sets the
    servers of a fleet of N: ``fixed`` (default) keeps ``edge_slots``/``cloud_slots`` and the max loads,
    so contention grows with N; ``per_drone`` scales the slots by N / 4 (rounded up) and the max loads
    by N / 4, per-slot speeds unchanged (``docs/simulator.md#server-capacity-as-the-fleet-grows``).

    ## Action Space
    ``Discrete(3)`` per drone, applied to the head of its queue: ``0`` local, ``1`` edge, ``2`` cloud.
    An empty queue makes the action a no-op. Refused actions (busy drone, empty battery, target full,
    link down) cost ``penalty_invalid``. Any other value raises ``ValueError``. ``step`` takes a dict
    ``{agent: action}`` with exactly the live agents as keys (a list raises ``TypeError``, a missing
    or unknown agent ``ValueError``); :meth:`step_lists` takes a list in agent order.

    ## Observation Space
    ``obs_layout="local"``: a ``Box(16,)`` float32 per drone (``docs/simulator.md#observations``;
    names, indices and scales in :mod:`fv_sb3.env.layout`): queue length / 10,
    head deadline ratio, head priority, pending stream / 10, battery, load / max load, busy slots /
    slots, available, speed / 20, drain x 100, bandwidth / 15, latency / 200 ms, connected, loss rate,
    edge busy slots / slots, cloud busy slots / slots. The link features show the state drawn at the
    start of the step just played; the next action meets a newly drawn state.
    ``obs_layout="ctde"``: ``local (16) | agent one-hot (N) | global state (16 N + 7)``, for CTDE learners.
    The observation options (``obs_head_chunk``, ``obs_steps_left``, ``obs_battery_chunks``; off by default,
    :mod:`fv_sb3.env.obs_options`) append K features to each drone's local part in both layouts and in the
    global state: ``16 + K`` local features, ``(16 + K) N + 7`` state features.
    ``state()`` is the global state: the N local observations, then t / max_steps, edge load / max,
    edge busy / slots, cloud load / max, cloud busy / slots, in-flight uploads to the edge / 10 and
    to the cloud / 10 (71 features for N = 4).

    ## Rewards
    Table II, per drone, for its own actions and uploads (``docs/simulator.md#reward``); mission bonuses and
    deadline misses are split evenly over all drones. ``rewards`` holds each drone's own reward; the
    team reward is their sum. Every coefficient is an option; ``w_latency``/``w_energy`` (eq. 3)
    scale the latency terms by ``2 w_L`` and the energy terms by ``2 w_E``.

    ## Starting State
    Batteries full, nodes idle, each drone's first chunk queued (all chunks when streaming is off),
    links in the state drawn for ``t = 0``.

    ## Episode End
    Terminated when every queue, every pending stream and every upload is empty (and, with
    ``completion_mode="compute"``, every compute job has finished; the release does not wait for
    drone compute). Truncated at ``max_steps``. The final step's infos carry the episode's KPIs
    under ``"episode"``.

    ## Infos
    Per step and drone: ``reward`` (own), ``completed`` and ``latencies`` (its chunks completed this
    step), ``failed_transfers``, ``action_mask`` (int8 of 3, from the drone's own observation: the
    actions that dispatch its head chunk and always a way to wait, :func:`action_mask_bits`; exactly
    ``[1, 0, 0]`` on an empty queue). Final step: ``episode`` (the KPIs of
    ``docs/simulator.md#metrics`` and the chunk accounting
    ``chunks_total = chunks_processed + chunks_lost + chunks_unfinished``)
    and ``drone`` (that drone's own totals).

    ## Arguments
    ``parallel_env(scenario="network_aware", obs_layout="local", render_mode=None, **options)``:
    a preset from :func:`~fv_sb3.env.list_presets` (``docs/simulator.md#presets``), with any :class:`~fv_sb3.env.EnvConfig` option
    overridden by keyword, e.g. ``parallel_env("network_aware", n_drones=8, edge_busy_prob=0.3)``.
    Or ``FieldVisionEnv(config=EnvConfig(...))``.
    ``step_lists(actions)`` is ``step`` without the dicts, for vectorised wrappers: the actions as a
    list in agent order, the observations returned as one array's rows, the rewards and infos as lists.

    ## Rendering
    ``render_mode`` is given at construction (``metadata["render_modes"]``); ``render()`` returns the
    frame of the state after the last step: ``"ansi"``, a text with each drone's queue, battery, link
    and last action, then the edge and the cloud; ``"rgb_array"``, an ``(H, W, 3)`` uint8 image of the
    field, the drones on their survey paths (the pathloss model's positions; nominal for the other
    models), each link coloured by its bandwidth, and the queues (``docs/simulator.md#rendering``;
    ``experiments/render.py`` writes an episode as a GIF).

    ## Randomness
    Only from the env's own generator, created by ``reset(seed=...)`` (fresh OS entropy when no seed
    was ever given; a copy made by pickling never shares its original's stream). A seed is ``None``
    or an integer >= 0 (Python or NumPy); anything else raises ``ValueError``. The same seed gives
    the same episode bit for bit.

    ## Lifecycle
    ``step`` before the first ``reset``, after the episode ended (``agents`` is empty) or after
    ``close`` raises ``RuntimeError`` saying which. ``close()`` ends the episode; as in Gymnasium
    and PettingZoo, ``reset`` reopens a closed env for a new episode (the env holds no outside
    resource), while ``step``, ``state`` and ``render`` need that ``reset`` first.

    ## Version History
    * v0: initial release; reproduces the authors' released simulator in the reference presets.
    """

    metadata: dict[str, Any] = {"name": "fieldvision_v0", "render_modes": ["ansi", "rgb_array"], "is_parallelizable": True}

    def __init__(
        self, config: EnvConfig | None = None, obs_layout: str = "local", render_mode: str | None = None
    ) -> None:
        if obs_layout not in OBS_LAYOUTS:
            raise ValueError(f"invalid obs_layout={obs_layout!r}: allowed {', '.join(OBS_LAYOUTS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"invalid render_mode={render_mode!r}: allowed None or {self.metadata['render_modes']}")
        self.config = cfg = config if config is not None else EnvConfig()
        self.obs_layout = obs_layout
        self.render_mode = render_mode
        self.possible_agents = list(cfg.agent_names)
        self.agents: list[str] = []
        n = self.n_drones = cfg.n_drones
        self._n_extra = k = extra_dim(cfg)  # observation options (fv_sb3.env.obs_options): K features per drone
        self.state_dim = state_dim(n, k)
        obs_dim = LOCAL_OBS_DIM + k if obs_layout == "local" else ctde_obs_dim(n, k)
        self._obs_space = spaces.Box(0.0, np.inf, shape=(obs_dim,), dtype=np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, np.inf, shape=(self.state_dim,), dtype=np.float32)
        self._network = make_network(cfg)
        self._onehot = np.eye(n, dtype=np.float32)
        specs = {
            "MPD": (cfg.mpd_speed_mb, cfg.mpd_slots, cfg.mpd_max_load_mb, cfg.mpd_drain_per_mb),
            "LPD": (cfg.lpd_speed_mb, cfg.lpd_slots, cfg.lpd_max_load_mb, cfg.lpd_drain_per_mb),
        }
        self._drone_specs = [specs[c] for c in cfg.classes]
        # static local features: available, speed / 20, drain x 100
        self._static = [(1.0, s / SPEED_SCALE_MB, d * DRAIN_SCALE) for s, _, _, d in self._drone_specs]
        lat_w, en_w = 2.0 * cfg.w_latency, 2.0 * cfg.w_energy
        self._w = {
            "delay_cap": cfg.delay_cap * lat_w,
            "delay": cfg.delay_coef * lat_w,
            "queue": cfg.queue_coef * lat_w,
            "miss": cfg.penalty_deadline_miss * lat_w / n,
            "battery": cfg.battery_coef * en_w,
            "empty": cfg.penalty_battery_empty * en_w,
            "bonus": cfg.reward_task_complete / n,
        }
        self._compute_mode = cfg.completion_mode == "compute"
        self._wallclock = cfg.deadline_mode == "wallclock"
        self._rng: np.random.Generator | None = None
        self._closed = False
        self._renderer: FrameRenderer | None = None  # made on the first rgb_array frame
        self._last_acts: list[int] | None = None

    @property
    def network(self) -> NetworkModel:
        """The network model drawing this env's links (``network_model``), e.g. a trace's per-drone offsets."""
        return self._network

    # ---- PettingZoo API -------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        try:
            return self.observation_spaces[agent]
        except (KeyError, TypeError):
            raise self._unknown_agent("observation_space", agent) from None

    def action_space(self, agent: str) -> spaces.Discrete:
        try:
            return self.action_spaces[agent]
        except (KeyError, TypeError):
            raise self._unknown_agent("action_space", agent) from None

    def _unknown_agent(self, method: str, agent: Any) -> UnknownAgentError:
        return UnknownAgentError(
            f"{method}(agent={agent!r}): no such agent; possible agents are {self.possible_agents}"
        )

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_rng"] = None  # a copy must not share its original's random stream
        state["_renderer"] = None  # a figure is not copied: the copy draws its own
        return state

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``seed`` (``None`` or an integer >= 0) reseeds the env's generator.
        ``options`` is accepted for the PettingZoo API and unused. Reopens a closed env."""
        if seed is not None:
            if not (seed.__class__ is int or isinstance(seed, np.integer)) or seed < 0:
                raise ValueError(
                    f"reset(seed={seed!r}): invalid seed of type {type(seed).__name__}; allowed None or an "
                    "integer >= 0 (a Python int or a NumPy integer)"
                )
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._closed = False
        cfg, rng, n = self.config, self._rng, self.n_drones
        self.agents = list(self.possible_agents)
        self.t = 0
        self._traces: list[NetworkTrace] = []  # blocks of link states drawn so far
        self._step_links: list[list[list[float]]] = []  # per step and drone: the 8 numbers of link_block
        self._step_conn: list[list[bool]] = []  # per step and drone: link up
        self._link_state(0)
        chunks, self._tasks = schedule(cfg, rng)
        self._edge_busy = (
            (rng.random(cfg.max_steps + 1) < cfg.edge_busy_prob).tolist()
            if cfg.edge_busy_prob > 0
            else [False] * (cfg.max_steps + 1)
        )
        # chunks come in arrival order: those arriving at t = 0 are queued, the rest pending
        first_later = [next((k for k, c in enumerate(cs) if c.arrival_t > 0), len(cs)) for cs in chunks]
        self._queues = [deque(cs[:k]) for cs, k in zip(chunks, first_later)]
        self._pending = [deque(cs[k:]) for cs, k in zip(chunks, first_later)]
        self._next_arrival = min((p[0].arrival_t for p in self._pending if p), default=NEVER)
        self._next_deadline = min((task.deadline_t for task in self._tasks), default=NEVER)
        self._drones = [Node(s, k, m, d) for s, k, m, d in self._drone_specs]
        servers = cfg.server_capacity  # server_scaling: fixed, or scaled with the fleet size
        self._edge = Node(cfg.edge_speed_mb, *servers["edge"])
        self._cloud = Node(cfg.cloud_speed_mb, *servers["cloud"])
        self._battery = [1.0] * n
        # uploads in flight, per drone and target (0: edge, 1: cloud): all of a drone's uploads to a
        # target move at the same rate and fail together, so each group is a heap of
        # (cumulative-MB threshold, sequence, chunk, first-step MB, start step) against the
        # group's cumulative MB moved
        self._uploads: list[list[list]] = [[[], []] for _ in range(n)]
        self._moved = [[0.0, 0.0] for _ in range(n)]
        self._n_uploads = [0, 0]
        self._upload_seq = 0
        self._n_total = sum(len(cs) for cs in chunks)
        self._n_done = 0
        self._n_on_time = 0
        self._n_lost = 0
        self._latencies: list[float] = []
        self._drone_done = [0] * n
        self._drone_lost = [0] * n
        self._step_rewards: list[list[float]] = []  # per step, each drone's reward
        self._act_counts = [0, 0, 0]
        self._dec_counts = [0, 0, 0]
        self._last_acts = None
        obs = self._observe()
        masks = self._last_masks
        infos = {a: {"action_mask": masks[i]} for i, a in enumerate(self.agents)}
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise self._not_running("step")
        agents = self.agents
        rows, rew, terminated, truncated, infos = self._play(self._parse_actions(actions))
        return (dict(zip(agents, rows)), dict(zip(agents, rew)), dict.fromkeys(agents, terminated),
                dict.fromkeys(agents, truncated), dict(zip(agents, infos)))

    def step_lists(self, acts: list[int]) -> tuple[np.ndarray, list[float], bool, bool, list[dict[str, Any]]]:
        """:meth:`step` without the dicts: the drones' actions in agent order (checked as :meth:`step`
        checks them); returns the observations as the rows of one array, the rewards, terminated,
        truncated and the infos, in agent order. For vectorised wrappers (``fv_sb3.marl.vec_env``), which
        would otherwise build and unpack five dicts per step."""
        if not self.agents:
            raise self._not_running("step_lists")
        if len(acts) != self.n_drones:
            raise ValueError(f"step_lists() needs one action per drone ({self.n_drones}), got {len(acts)}")
        try:
            valid = [_ACTION_INDEX[a] for a in acts]
        except (KeyError, TypeError):  # which one, and why, in the dict API's words
            valid = self._parse_actions(dict(zip(self.agents, acts)))
        return self._play(valid)

    def _play(self, acts: list[int]) -> tuple[np.ndarray, list[float], bool, bool, list[dict[str, Any]]]:
        """One step of the simulation from valid actions (:meth:`step_lists`' result), phase by phase."""
        n = self.n_drones
        t = self.t = self.t + 1
        self._last_acts = acts  # for render()
        conn = self._link_state(t)
        rew = [0.0] * n
        done_now: list[list[float]] = [[] for _ in range(n)]
        failed = [0] * n
        n_done_before, n_lost_before = self._n_done, self._n_lost
        self._release_streamed(t)  # 1. streamed chunks arrive
        self._apply_actions(acts, t, conn, rew, done_now)  # 2. each drone's action, in agent order
        if self._n_uploads[0] or self._n_uploads[1]:  # 3. uploads advance, including those started this step
            self._advance_uploads(t, conn, rew, done_now, failed)
        self._advance_compute(t, done_now)  # 4. compute advances
        # 5. queue deadlines tick down: evaluated lazily from each chunk's tick_start
        self._penalize(rew)  # 6. per-drone penalties, then mission bonuses and misses
        if self._n_done != n_done_before or self._n_lost != n_lost_before or t >= self._next_deadline:
            self._score_tasks(t, rew)
        terminated = self._mission_over()
        truncated = (not terminated) and t >= self.config.max_steps
        self._step_rewards.append(rew)
        rows = self._observe_rows()
        infos = [
            {"reward": r, "completed": len(d), "latencies": d, "failed_transfers": f, "action_mask": m}
            for r, d, f, m in zip(rew, done_now, failed, self._last_masks)
        ]
        if terminated or truncated:
            self._end_episode(infos)
        return rows, rew, terminated, truncated, infos

    def _not_running(self, method: str) -> RuntimeError:
        """The error of a call that needs a running episode: before reset, after the end, after close."""
        if self._closed:
            return RuntimeError(f"{method}() called on a closed env: call reset(seed=...) to reopen it for a new episode")
        if not hasattr(self, "t"):
            return RuntimeError(f"{method}() called before reset(): call reset(seed=...) first")
        return RuntimeError(
            f"{method}() called after the episode ended (every agent terminated or truncated at t={self.t}): "
            "call reset() to start a new episode"
        )

    def state(self) -> np.ndarray:
        if self._closed or not hasattr(self, "_state_flat"):
            raise self._not_running("state")
        return np.array(self._state_flat, dtype=np.float32)

    def render(self) -> str | np.ndarray | None:
        """The frame of the state after the last step (``docs/simulator.md#rendering``): with
        ``render_mode="ansi"`` a text (each drone's queue, battery, link and last action, then the edge
        and the cloud), with ``"rgb_array"`` an ``(H, W, 3)`` uint8 image (the field, the drones on their
        survey paths with their links coloured by bandwidth, the queues); ``None`` without a render mode."""
        if self.render_mode is None:
            return None
        if self._closed or not hasattr(self, "t"):
            raise self._not_running("render")
        state = self._frame_state()
        if self.render_mode == "ansi":
            return ansi_frame(state)
        if self._renderer is None:
            self._renderer = FrameRenderer()
        return self._renderer.rgb(state)

    def _frame_state(self) -> FrameState:
        """What a frame shows of the state after step ``t``."""
        cfg, t, n = self.config, self.t, self.n_drones
        trace, j = self._traces[t // _TRACE_BLOCK], t % _TRACE_BLOCK
        edge, cloud = self._edge, self._cloud
        return FrameState(
            t=t, max_steps=cfg.max_steps, network_model=cfg.network_model, agents=tuple(self.possible_agents),
            queue=np.array([len(q) for q in self._queues]), pending=np.array([len(p) for p in self._pending]),
            uploads=np.array([len(g[0]) + len(g[1]) for g in self._uploads]), battery=np.array(self._battery),
            load_mb=np.array([d.load for d in self._drones]), bandwidth_mbps=trace.bandwidth[j].copy(),
            latency_ms=trace.latency[j].copy(), loss=trace.loss[j].copy(), connected=trace.connected[j].copy(),
            last_action=None if self._last_acts is None else tuple(self._last_acts),
            queue_max=max(10, cfg.chunks_per_drone if cfg.task_model == "mosaic"
                          else cfg.tasks_per_drone * cfg.chunks_per_task_max),
            edge_uploads=self._n_uploads[0], cloud_uploads=self._n_uploads[1],
            edge_jobs=len(edge.waiting) + len(edge.running), cloud_jobs=len(cloud.waiting) + len(cloud.running),
            edge_load_mb=edge.load, cloud_load_mb=cloud.load, done=self._n_done, lost=self._n_lost, total=self._n_total,
            positions_m=survey_positions(cfg, n, np.array([t]))[0], paths_m=survey_lanes(cfg, n),
            field_m=(cfg.field_width_m, cfg.field_length_m),
            station_m=(float(cfg.ground_station_xy_m[0]), float(cfg.ground_station_xy_m[1])),
        )

    def close(self) -> None:
        """End the episode; ``step`` then raises until ``reset`` reopens the env. Idempotent."""
        self._closed = True
        self.agents = []

    # ---- dynamics -------------------------------------------------------------------------------
    def _link_state(self, t: int) -> list[bool]:
        """Enter step ``t``'s link state; return whether each drone's link is up. Blocks of the trace
        are drawn on first use, in order, and turned into Python lists once, so a step only indexes."""
        while t >= len(self._step_conn):
            start = len(self._traces) * _TRACE_BLOCK
            assert self._rng is not None, "reset() draws the generator before the first link state"
            tr = self._network.sample(self._rng, self.n_drones, start, start + _TRACE_BLOCK)
            self._traces.append(tr)
            self._step_links += link_block(tr, self.config.link_overheads).tolist()
            self._step_conn += tr.connected.tolist()
        self._links = self._step_links[t]
        self._conn = conn = self._step_conn[t]
        return conn

    def _parse_actions(self, actions: dict[str, Any]) -> list[int]:
        """The actions of a ``step`` call as valid ints in agent order; a clear error otherwise."""
        try:
            acts = [_ACTION_INDEX[actions[a]] for a in self.agents]
            if len(actions) == len(acts):
                return acts
        except (LookupError, TypeError):
            pass  # not a dict, a missing or extra agent, or an invalid value: find which, below
        agents = self.agents
        if not isinstance(actions, Mapping):
            hint = " (or step_lists(actions) for a list in agent order)" if isinstance(actions, (list, tuple, np.ndarray)) else ""
            raise TypeError(
                f"actions must be a dict {{agent: action}} with one entry per live agent {agents}, "
                f"got a {type(actions).__name__}{hint}"
            )
        live = set(agents)
        extra = [k for k in actions if k not in live]
        missing = [a for a in agents if a not in actions]
        if extra:
            also = f" and none for {missing}" if missing else ""
            raise ValueError(
                f"actions for unknown agents {extra}{also}: step() takes one action per live agent {agents}"
            )
        if missing:
            more = f" (and {missing[1:]})" if len(missing) > 1 else ""
            raise ValueError(
                f"missing action for agent {missing[0]!r}{more}: step() needs one action per live agent {agents}"
            )
        raw = [actions[a] for a in agents]
        for k, v in enumerate(raw):
            if v.__class__ is int and 0 <= v <= 2:
                continue
            try:
                iv = int(v)
            except (TypeError, ValueError):
                iv = -1
            if iv != v or not 0 <= iv <= 2:
                raise ValueError(
                    f"invalid action {v!r} for agent {self.agents[k]!r}: allowed 0 (local), 1 (edge), 2 (cloud)"
                )
            raw[k] = iv
        return raw

    # ---- observations ---------------------------------------------------------------------------
    def _observe(self) -> dict[str, np.ndarray]:
        """Observations after the step just played; also sets the global state and the action masks."""
        return dict(zip(self.possible_agents, self._observe_rows()))

    def _observe_rows(self) -> np.ndarray:
        """:meth:`_observe` as one array, a row per drone."""
        cfg, t, n = self.config, self.t, self.n_drones
        conn, links = self._conn, self._links
        edge, cloud = self._edge, self._cloud
        edge_busy = max(edge.busy / edge.slots, 1.0 if self._edge_busy[t] else 0.0)
        cloud_busy = cloud.busy / cloud.slots
        wallclock, bmin = self._wallclock, cfg.battery_min
        per_chunk = _PER_QUEUED_CHUNK
        flat: list[float] = []
        masks: list[np.ndarray] = []
        for q, p, node, b, st, li, up in zip(
            self._queues, self._pending, self._drones, self._battery, self._static, links, conn
        ):
            if q:
                h = q[0]
                # queue mode: after sub-step 5 of step t, i.e. as seen before sub-step 5 of step t + 1
                ratio = self._remaining(h, t if wallclock else t + 1, wallclock) / h.init_deadline
                prio = h.priority
                # actions that can succeed, from the drone's own observation (for masked learners)
                masks.append(_MASKS[(node.busy < node.slots and b > bmin, up)])
            else:
                ratio = prio = 0.0
                masks.append(_MASK_EMPTY)
            flat += (
                len(q) * per_chunk, ratio, prio, len(p) * per_chunk, b, node.load / node.max_load,
                node.busy / node.slots, st[0], st[1], st[2], li[0], li[1], li[2], li[3], edge_busy, cloud_busy,
            )
        n_edge, n_cloud = self._n_uploads
        flat += (
            t / cfg.max_steps, edge.load / edge.max_load, edge_busy, cloud.load / cloud.max_load, cloud_busy,
            n_edge * _PER_UPLOAD, n_cloud * _PER_UPLOAD,
        )
        d = LOCAL_OBS_DIM
        if self._n_extra:  # each drone's option features after its 16, in the state as in the observations
            extra = extra_features(self).tolist()
            flat = [v for k in range(n) for v in (*flat[d * k : d * k + d], *extra[k])] + flat[d * n :]
            d += self._n_extra
        self._last_masks = masks
        self._state_flat = flat  # state() builds its own array from it
        state = np.array(flat, dtype=np.float32)  # private: the observations below may be views of it
        if self.obs_layout == "local":
            return state[: d * n].reshape(n, d)
        rows = np.empty((n, self._obs_space.shape[0]), dtype=np.float32)
        rows[:, :d] = state[: d * n].reshape(n, d)
        rows[:, d : d + n] = self._onehot
        rows[:, d + n :] = state
        return rows

    # ---- KPIs -----------------------------------------------------------------------------------
    def _episode_kpis(self) -> dict[str, Any]:
        total = self._n_total
        lats = self._latencies
        n_dec = sum(self._dec_counts)
        n_act = sum(self._act_counts)
        done, lost = self._n_done, self._n_lost

        def shares(counts: list[int], denom: int) -> dict[str, float]:
            return {name: (100.0 * c / denom if denom else 0.0) for name, c in zip(ACTIONS, counts)}

        return {
            "completion_rate": 100.0 * done / total,
            "on_time_rate": 100.0 * self._n_on_time / total,
            "deadline_violation": 100.0 - 100.0 * self._n_on_time / total,
            "episode_reward": sum(sum(r) for r in self._step_rewards),
            "mean_latency": sum(lats) / len(lats) if lats else 0.0,
            "median_latency": statistics.median(lats) if lats else 0.0,
            "latencies": list(lats),
            "battery_usage": 100.0 * (1.0 - sum(self._battery) / self.n_drones),
            "episode_length": self.t,
            "action_counts": dict(zip(ACTIONS, self._act_counts)),
            "decision_action_counts": dict(zip(ACTIONS, self._dec_counts)),
            "actions": shares(self._act_counts, n_act),
            "decision_actions": shares(self._dec_counts, n_dec),
            "chunks_total": total,
            "chunks_processed": done,
            "chunks_lost": lost,
            "chunks_unfinished": total - done - lost,
        }


def parallel_env(
    scenario: str = "network_aware", obs_layout: str = "local", render_mode: str | None = None, **options: Any
) -> FieldVisionEnv:
    """Build a preset (``list_presets()``) with any option overridden by keyword; a mixture spec
    ``mix:NAME,NAME,...`` or ``mix:reference`` gives a :class:`fv_sb3.env.mixture.MixtureEnv`.

    >>> env = parallel_env("network_aware", n_drones=8, edge_busy_prob=0.3)
    """
    if mixture_members(scenario) is not None:
        def member(name: str) -> FieldVisionEnv:
            return FieldVisionEnv(make_config(name, **options), obs_layout=obs_layout, render_mode=render_mode)

        make_config(scenario, **options)  # the members share a fleet
        return MixtureEnv(scenario, member)  # type: ignore[return-value]
    return FieldVisionEnv(make_config(scenario, **options), obs_layout=obs_layout, render_mode=render_mode)

"""The FieldVision multi-drone offloading simulator as a PettingZoo ``ParallelEnv``."""

from __future__ import annotations

import heapq
import statistics
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from fv_sb3.env.config import EnvConfig
from fv_sb3.env.layout import (
    ACTIONS,
    BANDWIDTH_SCALE_MBPS,
    CLOUD,
    DRAIN_SCALE,
    EDGE,
    LATENCY_SCALE_MS,
    LOCAL,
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
from fv_sb3.env.presets import make_config, mixture_members
from fv_sb3.env.render import FrameRenderer, FrameState, ansi_frame
from fv_sb3.env.tasks import Chunk, schedule

__all__ = [
    "FieldVisionEnv", "UnknownAgentError", "link_block", "parallel_env",
]

# the count features are multiplied by these reciprocals, which equal the literals 0.1 exactly
_PER_QUEUED_CHUNK = 1.0 / QUEUE_SCALE
_PER_UPLOAD = 1.0 / UPLOADS_SCALE
_EPS_MB = 1e-9  # MB: tolerance of "progress reaches size" and "load reaches 0"
_TRACE_BLOCK = 64  # steps of link states drawn at a time
_NEVER = 1 << 60  # a step that never comes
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


class _Node:
    """A compute node: a drone, the edge server or the cloud."""

    __slots__ = ("speed", "slots", "max_load", "drain", "load", "busy", "waiting", "running")

    def __init__(self, speed: float, slots: int, max_load: float, drain: float = 0.0) -> None:
        self.speed = speed  # MB per step per slot
        self.slots = slots
        self.max_load = max_load  # MB, scales the load feature only
        self.drain = drain  # battery per MB computed
        self.load = 0.0  # MB of accepted, uncomputed work
        self.busy = 0  # busy slots
        self.waiting: deque = deque()  # completion_mode=compute: FIFO of [remaining MB, chunk]
        self.running: list = []  # completion_mode=compute: jobs holding a slot


class FieldVisionEnv(ParallelEnv):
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
        self.state_dim = state_dim(n)
        obs_dim = LOCAL_OBS_DIM if obs_layout == "local" else ctde_obs_dim(n)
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
        self._next_arrival = min((p[0].arrival_t for p in self._pending if p), default=_NEVER)
        self._next_deadline = min((task.deadline_t for task in self._tasks), default=_NEVER)
        self._drones = [_Node(s, k, m, d) for s, k, m, d in self._drone_specs]
        servers = cfg.server_capacity  # server_scaling: fixed, or scaled with the fleet size
        self._edge = _Node(cfg.edge_speed_mb, *servers["edge"])
        self._cloud = _Node(cfg.cloud_speed_mb, *servers["cloud"])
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

    def _release_streamed(self, t: int) -> None:
        """Phase 1: the streamed chunks due by step ``t`` join their drone's queue."""
        if t < self._next_arrival:
            return
        nxt = _NEVER
        for i in range(self.n_drones):
            pend = self._pending[i]
            while pend and pend[0].arrival_t <= t:
                self._queues[i].append(pend.popleft())
            if pend and pend[0].arrival_t < nxt:
                nxt = pend[0].arrival_t
        self._next_arrival = nxt

    def _apply_actions(self, acts: list[int], t: int, conn: Any, rew: list[float], done_now: list[list[float]]) -> None:
        """Phase 2: each drone's action applies to the head of its queue, in agent order."""
        cfg, compute_mode, wallclock = self.config, self._compute_mode, self._wallclock
        edge, cloud, drones, battery = self._edge, self._cloud, self._drones, self._battery
        edge_refuses = self._edge_busy[t]
        act_counts, dec_counts = self._act_counts, self._dec_counts
        for i, (a, q) in enumerate(zip(acts, self._queues)):
            act_counts[a] += 1
            if not q:
                continue
            dec_counts[a] += 1
            ch = q[0]
            if a == LOCAL:
                node = drones[i]
                if node.busy < node.slots and battery[i] > cfg.battery_min:
                    q.popleft()
                    rew[i] += self._accept(ch, t, wallclock) + self._local_reward(ch.size, node.speed)
                    if compute_mode:
                        node.waiting.append([ch.size, ch])
                        node.load += ch.size
                        node.busy = min(node.slots, node.busy + 1)
                    else:
                        node.load += ch.size
                        node.busy += 1
                        self._complete(ch, t, wallclock, done_now)
                else:
                    rew[i] -= cfg.penalty_invalid
            else:
                target = edge if a == EDGE else cloud
                free = compute_mode or target.busy < target.slots
                if free and conn[i] and not (a == EDGE and edge_refuses):
                    q.popleft()
                    rew[i] += self._accept(ch, t, wallclock) + cfg.reward_offload
                    if a == CLOUD:
                        rew[i] -= cfg.cloud_cost / 2.0
                    self._start_upload(ch, i, a - 1, t)
                else:
                    rew[i] -= cfg.penalty_invalid

    def _advance_compute(self, t: int, done_now: list[list[float]]) -> None:
        """Phase 4: every node with work computes; a drone's battery drains with what it computed."""
        compute_mode, wallclock, battery = self._compute_mode, self._wallclock, self._battery
        for i, node in enumerate(self._drones):
            if node.load > 0.0:
                mb = self._compute(node, t, done_now, wallclock) if compute_mode else self._compute_bulk(node)
                battery[i] = max(0.0, battery[i] - node.drain * mb)
        for node in (self._edge, self._cloud):
            if node.load > 0.0:
                if compute_mode:
                    self._compute(node, t, done_now, wallclock)
                else:
                    self._compute_bulk(node)

    def _penalize(self, rew: list[float]) -> None:
        """Phase 6a: each drone's queue and battery penalties, and the empty-battery penalty."""
        w = self._w
        bmin, w_queue, w_battery = self.config.battery_min, w["queue"], w["battery"]
        for i, (q, b) in enumerate(zip(self._queues, self._battery)):
            rew[i] -= w_queue * len(q) + w_battery * (1.0 - b)
            if b <= bmin:
                rew[i] -= w["empty"]

    def _score_tasks(self, t: int, rew: list[float]) -> None:
        """Phase 6b: the team's bonus for each task finished and penalty for each task missed at step ``t``."""
        w = self._w
        team = 0.0
        nxt = _NEVER
        for task in self._tasks:
            if not task.finished and not task.lost and task.done >= task.n_chunks:
                task.finished = True
                team += w["bonus"]
            if not task.missed and not task.finished:
                if t >= task.deadline_t:
                    task.missed = True
                    team -= w["miss"]
                elif task.deadline_t < nxt:
                    nxt = task.deadline_t
        self._next_deadline = nxt
        if team:
            for i in range(self.n_drones):
                rew[i] += team

    def _mission_over(self) -> bool:
        """Nothing left to upload, queue, stream or (with compute modelled) compute."""
        terminated = not (self._n_uploads[0] or self._n_uploads[1]) and not any(self._queues) and not any(self._pending)
        if terminated and self._compute_mode:
            terminated = all(nd.load <= 0.0 for nd in self._drones) and self._edge.load <= 0.0 and self._cloud.load <= 0.0
        return terminated

    def _end_episode(self, infos: list[dict[str, Any]]) -> None:
        """The last step: every info gets the episode's KPIs and its drone's totals; no agent is left."""
        episode = self._episode_kpis()
        n = self.n_drones
        drone_reward = [0.0] * n
        for r in self._step_rewards:
            for i in range(n):
                drone_reward[i] += r[i]
        for i, info in enumerate(infos):
            info["episode"] = episode
            info["drone"] = {
                "reward": drone_reward[i],
                "completed": self._drone_done[i],
                "lost": self._drone_lost[i],
                "battery": self._battery[i],
            }
        self.agents = []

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

    def _accept(self, ch: Chunk, t: int, wallclock: bool) -> float:
        """A chunk leaves its queue: freeze its queue deadline; return the acceptance bonus
        ``priority_coef * priority + wait_coef * (initial deadline - deadline remaining)``."""
        rem = ch.rem_at_dispatch = self._remaining(ch, t, wallclock)
        return self.config.priority_coef * ch.priority + self.config.wait_coef * (ch.init_deadline - rem)

    @staticmethod
    def _remaining(ch: Chunk, t: int, wallclock: bool) -> float:
        """Deadline remaining at step ``t`` before sub-step 5 (queue mode) or at time ``t`` (wallclock)."""
        if wallclock:
            return max(0.0, ch.deadline_t - t)
        return max(0.0, ch.init_deadline - (t - ch.tick_start))

    def _local_reward(self, size: float, speed: float) -> float:
        cfg = self.config
        secs = size / speed
        x = min(1.0, secs / cfg.reward_local_time_ref_s)
        r = cfg.reward_local * (cfg.reward_local_floor + (1.0 - cfg.reward_local_floor) * (1.0 - x * x))
        if speed < cfg.slow_drone_speed_mb:
            r -= cfg.penalty_slow_drone
        return r - min(self._w["delay_cap"], self._w["delay"] * secs)

    def _complete(self, ch: Chunk, t: int, wallclock: bool, done_now: list[list[float]]) -> None:
        """Count a chunk as processed at step ``t``."""
        lat = float(t - ch.arrival_t)
        self._n_done += 1
        self._drone_done[ch.drone] += 1
        self._latencies.append(lat)
        done_now[ch.drone].append(lat)
        if wallclock:
            on_time = ch.deadline_t - t > 0
        else:
            on_time = ch.rem_at_dispatch > 0  # the queue deadline stopped when the chunk left the queue
        if on_time:
            self._n_on_time += 1
        ch.task.done += 1

    def _start_upload(self, ch: Chunk, i: int, g: int, t: int) -> None:
        li = self._links[i]
        rate, first = li[4 + g], li[6 + g]
        # progress(t) = moved(t) - offset, with moved(t) the group's cumulative MB after step t; the
        # upload moves `first` MB this step, so offset = moved(t-1) + rate - first
        threshold = self._moved[i][g] + rate - first + ch.size
        self._upload_seq += 1
        heapq.heappush(self._uploads[i][g], (threshold, self._upload_seq, ch, first, t))
        self._n_uploads[g] += 1

    def _advance_uploads(self, t, conn, rew, done_now, failed) -> None:
        """Sub-step 3: a drone whose link is down loses all its uploads; others move, some arrive."""
        e_tx = self.config.transmit_energy_per_mb
        n_uploads = self._n_uploads
        for i, (groups, moved, li) in enumerate(zip(self._uploads, self._moved, self._links)):
            if not (groups[0] or groups[1]):
                continue
            if not conn[i]:
                for g in (0, 1):
                    for entry in groups[g]:
                        entry[2].task.lost = True
                    k = len(groups[g])
                    self._n_lost += k
                    self._drone_lost[i] += k
                    n_uploads[g] -= k
                    failed[i] += k
                    groups[g] = []
                rew[i] -= self.config.penalty_transfer_failed * failed[i]
                continue
            moved_mb = 0.0
            for g in (0, 1):
                heap = groups[g]
                if not heap:
                    continue
                rate = li[4 + g]
                before = moved[g]
                now = moved[g] = before + rate
                if e_tx > 0.0:  # MB moved this step: `first` (capped) for new uploads, else up to `rate`
                    for thr, _, ch, first, start in heap:
                        moved_mb += min(first, ch.size) if start == t else min(rate, thr - before)
                while heap and heap[0][0] <= now + _EPS_MB:
                    ch = heapq.heappop(heap)[2]
                    n_uploads[g] -= 1
                    self._arrive(ch, g, t, rew, done_now)
            if e_tx > 0.0 and moved_mb > 0.0:
                self._battery[i] = max(0.0, self._battery[i] - e_tx * moved_mb)

    def _arrive(self, ch: Chunk, g: int, t: int, rew: list[float], done_now) -> None:
        """An upload arrives: the release counts the chunk processed now; repair 2 queues it for compute."""
        node = self._edge if g == 0 else self._cloud
        if g == 1:
            rew[ch.drone] -= self.config.cloud_cost / 2.0
        node.load += ch.size
        if self._compute_mode:
            node.waiting.append([ch.size, ch])
        else:
            node.busy = min(node.slots, node.busy + 1)
            self._complete(ch, t, self._wallclock, done_now)

    @staticmethod
    def _compute_bulk(node: _Node) -> float:
        """Release model: the node computes ``speed * slots`` MB of its aggregate load; 0 load frees slots."""
        mb = min(node.load, node.speed * node.slots)
        node.load -= mb
        if node.load <= _EPS_MB:
            node.load = 0.0
            node.busy = 0
        return mb

    def _compute(self, node: _Node, t: int, done_now, wallclock: bool) -> float:
        """Repair 2: FIFO jobs, each slot computes ``speed`` MB of one job; a chunk completes when its job does."""
        running, waiting = node.running, node.waiting
        while waiting and len(running) < node.slots:
            running.append(waiting.popleft())
        total = 0.0
        still = []
        for job in running:
            mb = min(job[0], node.speed)
            job[0] -= mb
            total += mb
            if job[0] <= _EPS_MB:
                self._complete(job[1], t, wallclock, done_now)
            else:
                still.append(job)
        node.running = still
        node.load = max(0.0, node.load - total)
        if not still and not waiting:
            node.load = 0.0
        node.busy = len(still) + min(len(waiting), node.slots - len(still))
        return total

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
        self._last_masks = masks
        self._state_flat = flat  # state() builds its own array from it
        state = np.array(flat, dtype=np.float32)  # private: the observations below may be views of it
        if self.obs_layout == "local":
            rows = state[: LOCAL_OBS_DIM * n].reshape(n, LOCAL_OBS_DIM)
        else:
            rows = np.empty((n, self._obs_space.shape[0]), dtype=np.float32)
            rows[:, :LOCAL_OBS_DIM] = state[: LOCAL_OBS_DIM * n].reshape(n, LOCAL_OBS_DIM)
            rows[:, LOCAL_OBS_DIM : LOCAL_OBS_DIM + n] = self._onehot
            rows[:, LOCAL_OBS_DIM + n :] = state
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

"""Typed, validated options of the FieldVision simulator.

Every option of the simulator is one field of :class:`EnvConfig`: its type, default, help text and
validation rule live there and nowhere else. Presets (:mod:`fv_sb3.env.presets`), YAML files and the
command-line flags of every script are derived from these fields.

Options have globally unique, flat names (``n_drones``, ``edge_busy_prob``, ``reward_offload``...)
grouped in sections (``fleet``, ``network``, ``tasks``, ``episode``, ``repairs``, ``reward``) for
``--help`` and YAML readability. A YAML file may be flat or nested by section. The model behind the
options is described in ``docs/simulator.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fv_sb3.env.network import NETWORK_MODELS
from fv_sb3.env.network.tracefile import COLUMNS as TRACE_COLUMNS
from fv_sb3.env.network.tracefile import DRONE_RULE as TRACE_DRONE_RULE
from fv_sb3.env.network.tracefile import TraceFileError, read_trace
from fv_sb3.inputs import InputError, not_allowed, read_text, yaml_problem

DRONE_CLASSES = ("MPD", "LPD")
"""Known drone classes: high-capability (MPD) and low-capability (LPD), Table I."""

SERVER_SCALINGS = ("fixed", "per_drone")
"""Values of ``server_scaling``: how the edge and cloud capacity follows the fleet size."""
REFERENCE_FLEET = 4
"""Fleet size the edge and cloud options describe (Table I); ``server_scaling=per_drone`` scales by n_drones / this."""

SECTIONS = ("fleet", "network", "tasks", "episode", "repairs", "reward")


class ConfigError(InputError):
    """An option has an invalid value or does not exist, or an env config file cannot be used."""


def _opt(default: Any, help: str, section: str, check: str | None = None, choices: tuple | None = None):
    """Declare an option: ``check`` is one of ``positive``, ``nonneg``, ``prob``, ``int_pos``, ``int_nonneg``."""
    meta = {"help": help, "section": section, "check": check, "choices": choices}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class EnvConfig:
    """All options of the FieldVision simulator (described in ``docs/simulator.md``).

    Defaults are the ``network_aware`` reference preset, the scenario of the paper's Table III.
    """

    # ---- fleet (the paper's Table I; docs/simulator.md#entities) ----------------------------
    n_drones: int = _opt(4, "number of drones (agents)", "fleet", "int_pos")
    drone_classes: tuple[str, ...] = _opt(
        (), "class of each drone in agent order (MPD or LPD); empty: first half MPD, rest LPD", "fleet"
    )
    mpd_speed_mb: float = _opt(20.0, "MPD compute speed, MB per step (per slot)", "fleet", "positive")
    mpd_max_load_mb: float = _opt(20.0, "MPD max load, MB (only scales the load feature)", "fleet", "positive")
    mpd_slots: int = _opt(1, "MPD compute slots", "fleet", "int_pos")
    mpd_drain_per_mb: float = _opt(0.005, "MPD battery drain per MB computed", "fleet", "nonneg")
    lpd_speed_mb: float = _opt(5.0, "LPD compute speed, MB per step (per slot)", "fleet", "positive")
    lpd_max_load_mb: float = _opt(10.0, "LPD max load, MB (only scales the load feature)", "fleet", "positive")
    lpd_slots: int = _opt(1, "LPD compute slots", "fleet", "int_pos")
    lpd_drain_per_mb: float = _opt(0.010, "LPD battery drain per MB computed", "fleet", "nonneg")
    edge_speed_mb: float = _opt(40.0, "edge server compute speed, MB per step per slot", "fleet", "positive")
    edge_max_load_mb: float = _opt(40.0, "edge max load, MB (scales the global edge-load feature)", "fleet", "positive")
    edge_slots: int = _opt(4, "edge server slots", "fleet", "int_pos")
    cloud_speed_mb: float = _opt(100.0, "cloud compute speed, MB per step per slot", "fleet", "positive")
    cloud_max_load_mb: float = _opt(1000.0, "cloud max load, MB (scales the global cloud-load feature)", "fleet", "positive")
    cloud_slots: int = _opt(8, "cloud slots", "fleet", "int_pos")
    server_scaling: str = _opt(
        "fixed",
        "edge and cloud capacity as the fleet grows: fixed (edge_slots, cloud_slots and the max loads as given, "
        "so contention grows with n_drones), per_drone (slots x n_drones / 4 rounded up, max loads x n_drones / 4: "
        "each drone keeps the 4-drone fleet's share; the per-slot speeds are unchanged)",
        "fleet",
        choices=SERVER_SCALINGS,
    )
    battery_min: float = _opt(0.01, "battery at or below which a drone cannot compute and pays the empty penalty", "fleet", "prob")
    # the survey flight (docs/simulator.md#survey-paths): where the drones are, for network_model=pathloss and pictures
    field_width_m: float = _opt(1000.0, "width of the surveyed field, m (split into one strip per drone)", "fleet", "positive")
    field_length_m: float = _opt(1200.0, "length of the surveyed field, m (the direction of the survey lanes)", "fleet", "positive")
    survey_swath_m: float = _opt(125.0, "widest spacing of a drone's lawnmower lanes within its strip, m", "fleet", "positive")
    drone_speed_mps: float = _opt(10.0, "ground speed of a surveying drone, m/s (one step is 1 s)", "fleet", "nonneg")
    drone_altitude_m: float = _opt(50.0, "flight altitude above the ground station, m", "fleet", "nonneg")
    ground_station_xy_m: tuple[float, ...] = _opt(
        (500.0, 0.0), "position of the ground station (edge server, drone-link antenna) on the field, x,y in m", "fleet"
    )

    # ---- network (the paper's eq. 1, 5, 6; docs/simulator.md#network) -----------------------
    network_model: str = _opt(
        "sinusoid",
        "drone-to-ground link model: sinusoid (the paper's, every reference preset), markov (Gilbert-Elliott "
        "regimes), trace (replay of network_trace), pathloss (distance to the ground station along the survey path)",
        "network",
        choices=tuple(NETWORK_MODELS),
    )
    baseline_mbps: float = _opt(5.0, "baseline bandwidth of a drone link, Mbit/s", "network", "nonneg")
    amplitude_mbps: float = _opt(4.0, "amplitude of the bandwidth sinusoid, Mbit/s", "network", "nonneg")
    wavelength_steps: float = _opt(12.0, "period of the bandwidth sinusoid, steps", "network", "positive")
    noise_std_mbps: float = _opt(2.0, "std of the Gaussian bandwidth noise, Mbit/s", "network", "nonneg")
    connect_threshold_mbps: float = _opt(0.1, "a link is connected when bandwidth exceeds this, Mbit/s", "network", "nonneg")
    latency_base_ms: float = _opt(30.0, "link latency at full bandwidth, ms", "network", "nonneg")
    latency_span_ms: float = _opt(50.0, "extra latency as bandwidth falls to 0, ms", "network", "nonneg")
    latency_noise_ms: float = _opt(10.0, "std of the Gaussian latency noise, ms", "network", "nonneg")
    latency_min_ms: float = _opt(5.0, "floor of the link latency, ms", "network", "nonneg")
    loss_max: float = _opt(0.05, "loss rate as bandwidth falls to 0", "network", "prob")
    disconnected_latency_ms: float = _opt(2000.0, "latency reported while disconnected, ms", "network", "nonneg")
    disconnected_loss: float = _opt(0.3, "loss rate reported while disconnected", "network", "prob")
    cloud_bw_mean_mbps: float = _opt(200.0, "ground-to-cloud bandwidth mean, Mbit/s", "network", "positive")
    cloud_bw_std_mbps: float = _opt(20.0, "ground-to-cloud bandwidth std, Mbit/s", "network", "nonneg")
    cloud_bw_min_mbps: float = _opt(100.0, "ground-to-cloud bandwidth lower clip, Mbit/s", "network", "positive")
    cloud_bw_max_mbps: float = _opt(300.0, "ground-to-cloud bandwidth upper clip, Mbit/s", "network", "positive")
    cloud_latency_mean_ms: float = _opt(90.0, "ground-to-cloud latency mean, ms", "network", "nonneg")
    cloud_latency_std_ms: float = _opt(10.0, "ground-to-cloud latency std, ms", "network", "nonneg")
    cloud_latency_min_ms: float = _opt(50.0, "ground-to-cloud latency lower clip, ms", "network", "nonneg")
    cloud_latency_max_ms: float = _opt(150.0, "ground-to-cloud latency upper clip, ms", "network", "nonneg")
    # network_model=markov (docs/simulator.md#markov)
    markov_p_good_to_bad: float = _opt(0.05, "markov: probability per step that a good link turns bad", "network", "prob")
    markov_p_bad_to_good: float = _opt(0.25, "markov: probability per step that a bad link recovers", "network", "prob")
    markov_good_bw_mean_mbps: float = _opt(7.0, "markov: mean bandwidth in the good regime, Mbit/s", "network", "nonneg")
    markov_good_bw_std_mbps: float = _opt(1.5, "markov: bandwidth std in the good regime, Mbit/s", "network", "nonneg")
    markov_bad_bw_mean_mbps: float = _opt(0.5, "markov: mean bandwidth in the bad regime, Mbit/s", "network", "nonneg")
    markov_bad_bw_std_mbps: float = _opt(0.5, "markov: bandwidth std in the bad regime, Mbit/s", "network", "nonneg")
    markov_good_latency_mean_ms: float = _opt(35.0, "markov: mean latency in the good regime, ms", "network", "nonneg")
    markov_good_latency_std_ms: float = _opt(8.0, "markov: latency std in the good regime, ms", "network", "nonneg")
    markov_bad_latency_mean_ms: float = _opt(250.0, "markov: mean latency in the bad regime, ms", "network", "nonneg")
    markov_bad_latency_std_ms: float = _opt(80.0, "markov: latency std in the bad regime, ms", "network", "nonneg")
    markov_good_loss_mean: float = _opt(0.01, "markov: mean loss rate in the good regime", "network", "prob")
    markov_good_loss_std: float = _opt(0.01, "markov: loss-rate std in the good regime", "network", "nonneg")
    markov_bad_loss_mean: float = _opt(0.2, "markov: mean loss rate in the bad regime", "network", "prob")
    markov_bad_loss_std: float = _opt(0.1, "markov: loss-rate std in the bad regime", "network", "nonneg")
    # network_model=trace (docs/simulator.md#trace)
    network_trace: str = _opt(
        "", "trace: CSV file of recorded link states (columns step,drone,bandwidth_mbps,latency_ms,loss)", "network"
    )
    # network_model=pathloss (docs/simulator.md#path-loss)
    tx_power_dbm: float = _opt(20.0, "pathloss: drone transmit power, dBm", "network")
    pathloss_ref_db: float = _opt(40.0, "pathloss: path loss at the 1 m reference distance, dB", "network")
    pathloss_exponent: float = _opt(3.0, "pathloss: log-distance path-loss exponent", "network", "positive")
    shadowing_std_db: float = _opt(6.0, "pathloss: std of the log-normal shadowing, dB", "network", "nonneg")
    shadowing_decorrelation_m: float = _opt(
        50.0, "pathloss: distance flown over which shadowing decorrelates to 1/e, m (0: independent every step)",
        "network", "nonneg",
    )
    noise_dbm: float = _opt(-104.0, "pathloss: noise power over the channel (thermal over 2 MHz + a 7 dB noise figure), dBm", "network")
    channel_bandwidth_mhz: float = _opt(2.0, "pathloss: channel bandwidth of the Shannon capacity, MHz", "network", "positive")
    pathloss_latency_base_ms: float = _opt(30.0, "pathloss: link latency before propagation, ms", "network", "nonneg")
    pathloss_loss_mid_snr_db: float = _opt(-8.0, "pathloss: SNR at which the loss rate is 0.5, dB", "network")
    pathloss_loss_width_db: float = _opt(2.0, "pathloss: SNR scale of the logistic loss curve, dB", "network", "positive")

    # ---- tasks (docs/simulator.md#tasks) -------------------------------------------------------
    task_model: str = _opt(
        "mosaic",
        "mosaic: one mission of equal chunks per drone (release); paper: tasks of 15-25 MB chunks with "
        "priorities, priority-scaled deadlines and per-drone arrival rates (repair 4)",
        "tasks",
        choices=("mosaic", "paper"),
    )
    chunks_per_drone: int = _opt(12, "mosaic: chunks in each drone's mission", "tasks", "int_pos")
    chunk_size_mb: float = _opt(14.0, "mosaic: size of every chunk, MB", "tasks", "positive")
    base_deadline: int = _opt(20, "mosaic: a chunk's deadline, steps", "tasks", "int_pos")
    chunk_priority: float = _opt(0.7, "mosaic: priority of every chunk", "tasks", "prob")
    streaming: bool = _opt(True, "mosaic: chunks stream in (else all are queued at reset)", "tasks")
    stream_interval: int = _opt(3, "steps between streamed chunk arrivals (after the first at step 1)", "tasks", "int_pos")
    mission_deadline_slack: int = _opt(10, "mosaic: mission deadline = base_deadline + this, steps", "tasks", "int_nonneg")
    tasks_per_drone: int = _opt(4, "paper: tasks generated by each drone per episode", "tasks", "int_pos")
    chunks_per_task_min: int = _opt(2, "paper: fewest chunks in a task", "tasks", "int_pos")
    chunks_per_task_max: int = _opt(4, "paper: most chunks in a task", "tasks", "int_pos")
    chunk_size_min_mb: float = _opt(15.0, "paper: smallest chunk, MB (uniform)", "tasks", "positive")
    chunk_size_max_mb: float = _opt(25.0, "paper: largest chunk, MB (uniform)", "tasks", "positive")
    task_interval_steps: float = _opt(
        30.0, "paper: mean steps between a drone's task arrivals (exponential), before its rate factor", "tasks", "positive"
    )
    arrival_rate_spread: float = _opt(
        0.5, "paper: drone i's arrival rate factor spreads linearly over [1 - s/2, 1 + s/2]", "tasks", "nonneg"
    )
    priority_values: tuple[float, ...] = _opt((1.0, 0.7, 0.4), "paper: priority of high, medium, low tasks", "tasks")
    deadline_scales: tuple[float, ...] = _opt(
        (0.6, 0.8, 1.0),
        "paper: deadline = scale x nominal time (upload at baseline bandwidth + edge compute), for high, medium, low",
        "tasks",
    )

    # ---- episode -----------------------------------------------------------------------------
    max_steps: int = _opt(300, "truncation limit, steps", "episode", "int_pos")
    obs_head_chunk: bool = _opt(
        False, "append to each drone's local features (both layouts) the head chunk's size / 20 MB and its expected "
        "onboard compute and upload (to the edge, at the current link) times / 10 steps (docs/simulator.md#observation-options)",
        "episode"
    )
    obs_steps_left: bool = _opt(False, "append to each drone's local features the steps left in the episode / max_steps", "episode")
    obs_battery_chunks: bool = _opt(
        False, "append to each drone's local features the chunks of the scenario's mean size the battery can still compute / 10", "episode"
    )
    obs_context: bool = _opt(
        False, "append to each drone's local features the scenario's one-hot over the ten reference presets, all zeros for "
        "another scenario; under a mixture, the member each episode plays (docs/simulator.md#observation-options)", "episode"
    )

    # ---- repairs of the released simulator (docs/simulator.md#repairs) -----------------------
    deadline_mode: str = _opt(
        "queue",
        "queue: deadlines count down only while a chunk waits in its drone's queue (release); "
        "wallclock: a deadline is a time, checked when the result is ready (repair 1)",
        "repairs",
        choices=("queue", "wallclock"),
    )
    completion_mode: str = _opt(
        "dispatch",
        "dispatch: a chunk completes when dispatched locally or when its upload arrives (release); "
        "compute: when its compute finishes, with FIFO slot queues at edge and cloud (repair 2)",
        "repairs",
        choices=("dispatch", "compute"),
    )
    edge_busy_prob: float = _opt(0.0, "probability per step that the edge refuses new work (repair 3; Table I: 0.3)", "repairs", "prob")
    link_overheads: bool = _opt(
        False, "uploads pay the RTT (eq. 6) incl. the cloud link's latency, and loss cuts goodput (repair 5)", "repairs"
    )
    transmit_energy_per_mb: float = _opt(0.0, "battery drained per MB uploaded (repair 6)", "repairs", "nonneg")
    mission_deadline_mode: str = _opt(
        "fixed",
        "fixed: mission deadline at base_deadline + slack (release; can fall before the last arrival); "
        "feasible: last arrival + base_deadline + slack (repair 7)",
        "repairs",
        choices=("fixed", "feasible"),
    )

    # ---- reward (the paper's Table II, docs/simulator.md#reward; every coefficient is tunable) -
    reward_local: float = _opt(10.0, "scale of the local-processing reward", "reward")
    reward_local_floor: float = _opt(0.3, "fraction of reward_local kept however slow the compute", "reward", "prob")
    reward_local_time_ref_s: float = _opt(2.0, "compute time at which the local reward reaches its floor, s", "reward", "positive")
    penalty_slow_drone: float = _opt(2.0, "extra penalty for computing on a slow drone", "reward")
    slow_drone_speed_mb: float = _opt(10.0, "a drone slower than this (MB/step) pays penalty_slow_drone", "reward", "nonneg")
    delay_coef: float = _opt(0.5, "processing-delay penalty per second of compute", "reward", "nonneg")
    delay_cap: float = _opt(5.0, "cap of the processing-delay penalty", "reward", "nonneg")
    reward_offload: float = _opt(8.0, "reward when an offload is accepted (paid at once)", "reward")
    priority_coef: float = _opt(2.0, "reward per unit priority of an accepted chunk", "reward")
    wait_coef: float = _opt(0.1, "reward per step a chunk's deadline counted down before acceptance", "reward")
    cloud_cost: float = _opt(5.0, "cloud cost per task, paid half at start and half at arrival", "reward", "nonneg")
    penalty_transfer_failed: float = _opt(15.0, "penalty when a transfer fails (the chunk is lost)", "reward", "nonneg")
    penalty_invalid: float = _opt(1.0, "penalty for cannot-process / cannot-offload", "reward", "nonneg")
    queue_coef: float = _opt(0.1, "penalty per queued chunk per step", "reward", "nonneg")
    battery_coef: float = _opt(0.5, "penalty per step x (1 - battery)", "reward", "nonneg")
    penalty_battery_empty: float = _opt(10.0, "penalty per step while battery <= battery_min", "reward", "nonneg")
    reward_task_complete: float = _opt(40.0, "team bonus when a mission/task completes (split over drones)", "reward")
    penalty_deadline_miss: float = _opt(30.0, "team penalty when a mission/task deadline passes unfinished", "reward", "nonneg")
    w_latency: float = _opt(0.5, "eq. 3 weight w_L: latency terms (delay, queue, deadline miss) scale by 2 w_L", "reward", "prob")
    w_energy: float = _opt(0.5, "eq. 3 weight w_E = 1 - w_L: energy terms (battery) scale by 2 w_E", "reward", "prob")

    def __post_init__(self) -> None:
        validate(self)

    # ---- derived values --------------------------------------------------------------------
    @property
    def classes(self) -> tuple[str, ...]:
        """The class of each drone, in agent order."""
        if self.drone_classes:
            return tuple(self.drone_classes)
        n_mpd = (self.n_drones + 1) // 2
        return ("MPD",) * n_mpd + ("LPD",) * (self.n_drones - n_mpd)

    @property
    def server_capacity(self) -> dict[str, tuple[int, float]]:
        """``{"edge": (slots, max load MB), "cloud": (slots, max load MB)}`` as the simulator builds them.

        ``server_scaling=fixed``: the options as given. ``per_drone``: slots scaled by
        ``n_drones / REFERENCE_FLEET`` and rounded up (at least 1), so no drone gets less than its share
        in the reference fleet; the max loads (which only normalize the load features) scale by the same
        factor, so a load feature reads the same at the same per-drone load.
        """
        out = {"edge": (self.edge_slots, self.edge_max_load_mb), "cloud": (self.cloud_slots, self.cloud_max_load_mb)}
        if self.server_scaling == "fixed":
            return out
        f = self.n_drones / REFERENCE_FLEET
        return {k: (max(1, math.ceil(slots * f - 1e-9)), load * f) for k, (slots, load) in out.items()}

    @property
    def agent_names(self) -> tuple[str, ...]:
        """Agent names ``MPD_0, MPD_1, LPD_0, ...`` (numbered within each class)."""
        counts: dict[str, int] = {}
        names = []
        for c in self.classes:
            names.append(f"{c}_{counts.get(c, 0)}")
            counts[c] = counts.get(c, 0) + 1
        return tuple(names)

    def to_dict(self, nested: bool = False) -> dict[str, Any]:
        """Plain ``dict`` of the options (nested by section if asked), ready for YAML."""
        flat = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        if not nested:
            return flat
        out: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        for f in dataclasses.fields(self):
            out[f.metadata["section"]][f.name] = flat[f.name]
        return out

    def replace(self, **overrides: Any) -> EnvConfig:
        """A copy with some options changed (validated)."""
        return build_config(self, overrides)


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


FIELDS: dict[str, dataclasses.Field] = {f.name: f for f in dataclasses.fields(EnvConfig)}


def _fail(name: str, value: Any, allowed: str) -> None:
    raise ConfigError(not_allowed(name, value, allowed))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_option(name: str, v: Any) -> None:
    """Check one option's value on its own (type, range, choices); raise :class:`ConfigError` naming
    the option, the value and what is allowed. :func:`validate` adds the checks across options."""
    f = FIELDS[name]
    check, choices = f.metadata["check"], f.metadata["choices"]
    proto = _prototype(name)
    if choices is not None and v not in choices:
        _fail(name, v, "one of " + ", ".join(map(str, choices)))
    if isinstance(proto, bool):
        if not isinstance(v, bool):
            _fail(name, v, "true or false")
    elif isinstance(proto, tuple):
        if not isinstance(v, (tuple, list)):
            _fail(name, v, "a list")
    elif isinstance(proto, (int, float)) and check is None and not (_is_number(v) and math.isfinite(v)):
        _fail(name, v, "a finite number")
    if check is not None:
        if check.startswith("int") and (isinstance(v, bool) or not isinstance(v, int)):
            _fail(name, v, "an integer")
        if not _is_number(v) or not math.isfinite(v):
            _fail(name, v, "a finite number")
        if check in ("positive", "int_pos") and not v > 0:
            _fail(name, v, "a value > 0")
        if check in ("nonneg", "int_nonneg") and not v >= 0:
            _fail(name, v, "a value >= 0")
        if check == "prob" and not 0.0 <= v <= 1.0:
            _fail(name, v, "a probability in [0, 1]")
    if name == "drone_classes" and any(c not in DRONE_CLASSES for c in v):
        _fail("drone_classes", list(v), f"entries from {DRONE_CLASSES}")
    if name in ("priority_values", "deadline_scales") and (len(v) != 3 or not all(_is_number(x) and x > 0 for x in v)):
        _fail(name, list(v), "three positive numbers (high, medium, low)")
    if name == "arrival_rate_spread" and v >= 2.0:
        _fail(name, v, "a value in [0, 2)")
    if name == "ground_station_xy_m" and (len(v) != 2 or not all(_is_number(x) and math.isfinite(x) for x in v)):
        _fail(name, list(v), "two finite numbers x,y in m")
    if name == "network_trace" and not isinstance(v, str):
        _fail(name, v, "a path to a CSV file (a string)")


def validate(cfg: EnvConfig) -> None:
    """Check every option; raise :class:`ConfigError` naming the option, the value and what is allowed."""
    for name in FIELDS:
        check_option(name, getattr(cfg, name))
    if cfg.drone_classes and len(cfg.drone_classes) != cfg.n_drones:
        _fail(
            "drone_classes",
            list(cfg.drone_classes),
            f"one class per drone: n_drones={cfg.n_drones} (set one of the two, or both consistently)",
        )
    if abs(cfg.w_latency + cfg.w_energy - 1.0) > 1e-6:
        _fail("w_latency + w_energy", cfg.w_latency + cfg.w_energy, "exactly 1 (eq. 3)")
    if cfg.chunks_per_task_min > cfg.chunks_per_task_max:
        _fail("chunks_per_task_min", cfg.chunks_per_task_min, f"<= chunks_per_task_max={cfg.chunks_per_task_max}")
    if cfg.chunk_size_min_mb > cfg.chunk_size_max_mb:
        _fail("chunk_size_min_mb", cfg.chunk_size_min_mb, f"<= chunk_size_max_mb={cfg.chunk_size_max_mb}")
    if cfg.cloud_bw_min_mbps > cfg.cloud_bw_max_mbps:
        _fail("cloud_bw_min_mbps", cfg.cloud_bw_min_mbps, f"<= cloud_bw_max_mbps={cfg.cloud_bw_max_mbps}")
    if cfg.markov_p_good_to_bad + cfg.markov_p_bad_to_good <= 0.0:
        _fail(
            "markov_p_good_to_bad + markov_p_bad_to_good", 0.0,
            "a sum > 0 (the chain needs a stationary distribution to draw the first regime from)",
        )
    if cfg.network_model == "trace":
        check_trace(cfg)


def check_trace(cfg: EnvConfig) -> None:
    """Read the trace file of ``network_model: trace`` (cached) and check it fits the fleet; raise
    :class:`ConfigError` naming the file, the line and what is wrong."""
    if not cfg.network_trace:
        _fail("network_trace", cfg.network_trace, f"a CSV file of columns {','.join(TRACE_COLUMNS)} (network_model=trace replays it)")
    try:
        data = read_trace(cfg.network_trace)
    except TraceFileError as e:
        raise ConfigError(str(e)) from None
    if data.n_drones > cfg.n_drones:
        raise ConfigError(
            f"network_trace file {cfg.network_trace!r}, line {data.drone_lines[cfg.n_drones]}: drone {cfg.n_drones} is "
            f"out of range for n_drones={cfg.n_drones}: {TRACE_DRONE_RULE} (the file holds D={data.n_drones})"
        )


# ---- building configs from presets, keywords, YAML and the command line ----------------------


def _prototype(name: str) -> Any:
    """The default value of an option, whose type is the option's type."""
    f = FIELDS[name]
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[operator]


def _coerce(name: str, value: Any) -> Any:
    """Convert a value (possibly a string from the CLI or YAML) to the option's type."""
    f = FIELDS[name]
    proto = _prototype(name)
    try:
        if isinstance(proto, bool):
            if isinstance(value, str):
                low = value.strip().lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            if isinstance(value, (bool, int)) and value in (0, 1):
                return bool(value)
            raise ValueError
        if isinstance(proto, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            if isinstance(value, bool):
                raise ValueError
            return int(value) if isinstance(value, str) else value
        if isinstance(proto, float):
            if isinstance(value, bool):
                raise ValueError
            return float(value) if isinstance(value, (str, int)) else value
        if isinstance(proto, tuple):
            if isinstance(value, str):
                items = [x.strip() for x in value.split(",") if x.strip()]
            else:
                items = list(value)
            if name == "drone_classes":
                return tuple(str(x) for x in items)
            return tuple(float(x) for x in items)
        if isinstance(proto, str) and isinstance(value, os.PathLike):
            return os.fspath(value)
        return value
    except (TypeError, ValueError):
        allowed = _TYPE_WORDS.get(type(proto), type(proto).__name__)
        raise ConfigError(not_allowed(name, value, f"{allowed} ({f.metadata['help']})")) from None


_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a number", tuple: "a list (or comma-separated values)"}


def unknown_option_error(name: str) -> ConfigError:
    close = difflib.get_close_matches(name, FIELDS, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    script = sys.argv[0] if sys.argv and sys.argv[0].endswith(".py") else "experiments/evaluate.py"
    listing = "--help-env" if script.endswith("train.py") else "--help"
    return ConfigError(f"unknown option {name!r}.{hint} Options are listed by `python {script} {listing}`.")


def build_config(base: EnvConfig, overrides: Mapping[str, Any]) -> EnvConfig:
    """Return ``base`` with ``overrides`` applied (flat names), coerced and validated."""
    values = {}
    for k, v in overrides.items():
        if k not in FIELDS:
            raise unknown_option_error(k)
        values[k] = _coerce(k, v)
    if "drone_classes" in values and values["drone_classes"] and "n_drones" not in values:
        values["n_drones"] = len(values["drone_classes"])
    if "n_drones" in values and "drone_classes" not in values and base.drone_classes:
        values["drone_classes"] = ()
    return dataclasses.replace(base, **values)


def flatten(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """Accept flat options or options nested by section (``{"network": {"baseline_mbps": 5}}``)."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        if k in SECTIONS and isinstance(v, Mapping):
            out.update(v)
        else:
            out[k] = v
    return out


def load_yaml(path: str | Path, what: str = "env config file", keys: tuple[str, ...] = ("scenario",)) -> dict[str, Any]:
    """Read env options from a YAML file: a mapping of ``option: value``, flat or nested by section
    (``network: {baseline_mbps: 6.5}``), with optional top-level string ``keys`` (``scenario``). Returns the
    flat options (and those keys).

    :param what: the file's kind in messages (a scenario file reads ``name`` and ``preset`` through it)

    Every name and every value's type and range is checked here, so a mistake is reported with the
    file and, where it has one, the line: :class:`ConfigError` for a missing or unreadable file, text
    that is not UTF-8, malformed YAML, a document that is not a mapping, an unknown or repeated
    option, or a bad value. Checks across options (``w_latency + w_energy = 1`` ...) run when the
    config is built, as for every other source of options."""
    where = f"{what} {str(path)!r}"
    text = read_text(path, where, "a YAML file of env options", ConfigError)
    loader = yaml.SafeLoader(text)
    try:
        root = loader.get_single_node()
        data = loader.construct_document(root) if root is not None else None
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}{yaml_problem(e)}") from None
    finally:
        loader.dispose()
    if data is None:  # empty, or comments only: a file given by mistake, refused like an empty --hyperparams
        raise ConfigError(f"{where} holds no options (it is empty, or comments only): give lines of option: value, "
                          "or leave the file out to use the preset")
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"{where}: holds {_kind(data)}, expected a mapping of option: value "
            "(flat, e.g. 'edge_busy_prob: 0.3', or nested by section, e.g. 'repairs: {edge_busy_prob: 0.3}')"
        )
    lines = _key_lines(root, where)

    def at(key: Any) -> str:
        line = lines.get(str(key))
        return f"{where}, line {line}" if line else where

    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in SECTIONS:
            if value is None:
                continue
            if not isinstance(value, Mapping):
                raise ConfigError(f"{at(key)}: section {key!r} holds {_kind(value)}, expected a mapping of option: value")
            items = list(value.items())
        else:
            items = [(key, value)]
        for name, v in items:
            if name in keys and key == name:
                if not isinstance(v, str):
                    raise ConfigError(f"{at(name)}: {name}={v!r} is not allowed; allowed: a string"
                                      + (" (a preset name)" if name in ("scenario", "preset") else ""))
                out[name] = v
                continue
            if not isinstance(name, str) or name not in FIELDS:
                raise ConfigError(f"{at(name)}: {unknown_option_error(str(name))}")
            try:
                check_option(name, _coerce(name, v))
            except ConfigError as e:
                raise ConfigError(f"{at(name)}: {e}") from None
            out[name] = v
    return out


def _key_lines(root: Any, where: str) -> dict[str, int]:
    """Line (1-based) of each option of a YAML document, top level and inside sections; raise
    :class:`ConfigError` for an option given twice."""
    lines: dict[str, int] = {}
    sections: dict[str, int] = {}

    def visit(node: Any, in_section: bool) -> None:
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                continue
            key, line = key_node.value, key_node.start_mark.line + 1
            seen, what = (sections, "section") if not in_section and key in SECTIONS else (lines, "option")
            if key in seen:
                raise ConfigError(f"{where}, line {line}: {what} {key!r} given twice (lines {seen[key]} and {line}); keep one")
            seen[key] = line
            if seen is sections and isinstance(value_node, yaml.MappingNode):
                visit(value_node, True)

    if isinstance(root, yaml.MappingNode):
        visit(root, False)
    return {**sections, **lines}


def _kind(value: Any) -> str:
    """How a YAML value reads in a message: ``a list``, ``a string``, ``a number`` ..."""
    if isinstance(value, bool):
        return f"the boolean {value}"
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value!r}"
    names: dict[type, str] = {list: "a list", dict: "a mapping"}
    return names.get(type(value), f"a {type(value).__name__}")


def add_env_args(parser: argparse.ArgumentParser, listed: bool = True) -> None:
    """Add ``--env-config FILE``, ``--set KEY=VALUE`` and ``--env.OPTION VALUE`` flags for every option.

    The flags are generated from :class:`EnvConfig`; read them back with :func:`env_overrides_from_args`.

    :param listed: list every ``--env.OPTION`` in ``--help``; False: they work the same, and ``--help-env``
        lists them (a script whose own options come first)
    """
    title = "simulator options (any EnvConfig field; default: the preset's value)"
    g = parser.add_argument_group(title, None if listed else f"--env.OPTION VALUE sets any of the {len(FIELDS)} "
                                  "simulator options, listed by --help-env")
    add_override_args(g)
    if not listed:
        g.add_argument("--help-env", action=_EnvHelp, help="list every --env.OPTION flag and exit")
    for name, f in FIELDS.items():
        g.add_argument(
            f"--env.{name}", dest=f"env__{name}", metavar=name.upper(), default=None,
            help=f"[{f.metadata['section']}] {f.metadata['help']}" if listed else argparse.SUPPRESS,
        )


def add_override_args(parser: Any) -> None:
    """Add ``--env-config FILE`` and ``--set KEY=VALUE`` (repeatable) to ``parser`` (or an argument group)."""
    parser.add_argument("--env-config", metavar="FILE", default=None, help="YAML file of env options (flat or by section)")
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one env option, repeatable, e.g. --set edge_busy_prob=0.3 --set n_drones=8",
    )


class _EnvHelp(argparse.Action):
    """``--help-env``: print the simulator options' flags, then exit."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, default: Any = argparse.SUPPRESS,
                 help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: Any, values: Any, option_string: str | None = None) -> None:
        full = argparse.ArgumentParser(prog=parser.prog, usage=f"{parser.prog} [--env.OPTION VALUE ...]", add_help=False)
        add_env_args(full)
        full.print_help()
        parser.exit()


def env_overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Collect env overrides from ``--env-config``, ``--set`` and ``--env.X`` (later wins). Validates names."""
    out: dict[str, Any] = {}
    if getattr(args, "env_config", None):
        out.update(load_yaml(args.env_config))
        out.pop("scenario", None)
    for item in getattr(args, "set", []) or []:
        if "=" not in item:
            raise ConfigError(f"invalid --set {item!r}: expected KEY=VALUE, e.g. --set edge_busy_prob=0.3")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    for k, v in vars(args).items():
        if k.startswith("env__") and v is not None:
            out[k[5:]] = v
    for k in out:
        if k not in FIELDS:
            raise unknown_option_error(k)
    return out


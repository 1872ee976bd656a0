"""Scenario presets: named sets of :class:`~fv_sb3.env.config.EnvConfig` option values.

Reference presets reproduce the authors' released simulator (``docs/simulator.md#presets``).
``paper_*`` presets switch on every repair of ``docs/simulator.md#repairs`` (the values the paper
does not give are chosen here and documented in :data:`PAPER_REPAIRS`). The network-model presets
(:data:`NETWORK_PRESETS`) are ``network_aware`` with another drone-link model
(``docs/simulator.md#network-models``); they are not part of the paper's tables.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

from fv_sb3.env.config import ConfigError, EnvConfig, build_config

_REF_KEYS = (
    "chunks_per_drone", "chunk_size_mb", "base_deadline", "baseline_mbps", "amplitude_mbps",
    "wavelength_steps", "noise_std_mbps", "max_steps", "stream_interval",
)
_REF_VALUES: dict[str, tuple] = {
    # chunks, size MB, deadline, baseline, amplitude, wavelength, noise std, max steps, stream interval
    "network_aware": (12, 14, 20, 5.0, 4.0, 12, 2.0, 300, 3),
    "streaming_hard": (12, 14, 18, 5.5, 4.0, 20, 1.2, 300, 3),
    "rural_field": (10, 12, 25, 4.0, 2.5, 35, 1.0, 250, 4),
    "variable_terrain": (12, 12, 22, 5.0, 4.5, 15, 1.5, 300, 3),
    "weather_stress": (10, 10, 30, 4.5, 3.5, 25, 2.5, 250, 4),
    "peak_survey": (18, 16, 15, 6.0, 3.5, 20, 1.2, 400, 2),
    "easy": (6, 8, 40, 8.0, 3.0, 40, 0.5, 150, None),  # streaming off
    "medium": (10, 10, 25, 6.0, 4.0, 30, 0.8, 200, 5),
    "hard": (12, 12, 20, 5.5, 4.0, 25, 1.0, 300, 3),
    "stress": (15, 14, 16, 5.0, 4.5, 15, 1.5, 400, 2),
}


def _reference(values: tuple) -> dict[str, Any]:
    out = dict(zip(_REF_KEYS, values))
    out["chunk_size_mb"] = float(out["chunk_size_mb"])
    out["wavelength_steps"] = float(out["wavelength_steps"])
    if out["stream_interval"] is None:
        out["streaming"] = False
        del out["stream_interval"]
    return out


PAPER_REPAIRS: dict[str, Any] = {
    # 1. deadlines are times, checked when the result is ready
    "deadline_mode": "wallclock",
    # 2. a chunk completes when its compute finishes; FIFO slot queues at edge and cloud
    "completion_mode": "compute",
    # 3. Table I: the edge is busy (refuses new work) with probability 0.3 each step
    "edge_busy_prob": 0.3,
    # 4. tasks of 2-4 chunks of U(15, 25) MB, priority high/medium/low (1.0/0.7/0.4), deadlines
    #    0.6x/0.8x/1x the nominal upload-at-baseline + edge-compute time, a task every 30 steps on
    #    average per drone with rate factors spread over [0.75, 1.25] (the paper gives no values)
    "task_model": "paper",
    # 5. uploads pay the RTT (drone link latency, plus the cloud link's for the cloud) and loss cuts goodput
    "link_overheads": True,
    # 6. transmitting costs 0.002 battery per MB (40% of an MPD's compute drain; the paper gives no value)
    "transmit_energy_per_mb": 0.002,
    # 7. mission/task deadlines start from the last arrival, so they can be met
    "mission_deadline_mode": "feasible",
}

PRESETS: dict[str, dict[str, Any]] = {name: _reference(v) for name, v in _REF_VALUES.items()}
PRESETS["paper_network_aware"] = {**PRESETS["network_aware"], **PAPER_REPAIRS}

REFERENCE_PRESETS: tuple[str, ...] = tuple(_REF_VALUES)
"""The ten presets that reproduce the released simulator."""

EXAMPLE_TRACE = str(Path(__file__).resolve().parents[1] / "data" / "example_trace.csv")
"""The trace file shipped with the package (synthetic: see its header), replayed by ``network_trace``."""

NETWORK_PRESETS: tuple[str, ...] = ("network_markov", "network_trace", "network_pathloss")
"""``network_aware`` with the markov, trace (:data:`EXAMPLE_TRACE`) and pathloss drone links."""
PRESETS["network_markov"] = {**PRESETS["network_aware"], "network_model": "markov"}
PRESETS["network_trace"] = {**PRESETS["network_aware"], "network_model": "trace", "network_trace": EXAMPLE_TRACE}
PRESETS["network_pathloss"] = {**PRESETS["network_aware"], "network_model": "pathloss"}


def list_presets(network_models: bool = True) -> list[str]:
    """Names of every preset: the ten reference presets, the paper presets, then the network-model
    presets (:data:`NETWORK_PRESETS`); ``network_models=False`` leaves those out, giving the presets
    of the paper's tables (the ablation's generalization cells)."""
    return [p for p in PRESETS if network_models or p not in NETWORK_PRESETS]


MIX_PREFIX = "mix:"
MIX_GROUPS = {"reference": REFERENCE_PRESETS}
"""Named groups a mixture may stand for: ``mix:reference`` is the ten reference presets."""


def scenario_problem(scenario: str) -> str | None:
    """Why ``scenario`` is neither a preset (:func:`list_presets`) nor a mixture spec (:func:`mixture_members`): a
    message naming it and what is allowed, for a ``--scenario`` option; None when it is one of them."""
    try:
        if mixture_members(scenario) is not None:
            return None
    except ConfigError as exc:
        return f"--scenario: {exc}"
    presets = list_presets()
    if scenario in presets:
        return None
    return f"--scenario {scenario!r} is not allowed; allowed: {', '.join(presets)}, or a mixture mix:NAME,..."


def mixture_members(scenario: str) -> tuple[str, ...] | None:
    """The member presets of a mixture spec ``mix:NAME,NAME,...`` (or ``mix:reference``); None for a preset name.

    Raises :class:`ConfigError` for a malformed spec or an unknown member, naming it."""
    if not isinstance(scenario, str) or not scenario.startswith(MIX_PREFIX):
        return None
    body = scenario[len(MIX_PREFIX):]
    if body in MIX_GROUPS:
        return tuple(MIX_GROUPS[body])
    names = tuple(n.strip() for n in body.split(","))
    allowed = f"mix:NAME,NAME,... of presets ({', '.join(PRESETS)}) or mix:{'|'.join(MIX_GROUPS)}"
    if len(names) < 2 or not all(names):
        raise ConfigError(f"scenario {scenario!r}: a mixture needs at least two presets: {allowed}")
    for n in names:
        if n not in PRESETS:
            close = difflib.get_close_matches(n, PRESETS, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"scenario {scenario!r}: unknown member {n!r}: {allowed}.{hint}")
    if len(set(names)) != len(names):
        raise ConfigError(f"scenario {scenario!r}: a member appears twice: {allowed}")
    return names


def study_name(scenario: str) -> str:
    """The folder name of a scenario's study: the preset's name, ``mix_reference`` for ``mix:reference``,
    ``mix_a+b`` for ``mix:a,b``."""
    members = mixture_members(scenario)
    if members is None:
        return scenario
    body = scenario[len(MIX_PREFIX):]
    return "mix_" + (body if body in MIX_GROUPS else "+".join(members))


def make_config(scenario: str = "network_aware", **overrides: Any) -> EnvConfig:
    """Build the config of a preset with any option overridden by keyword (validated).

    For a mixture (:func:`mixture_members`) every member's config is built and checked, and the first
    member's is returned: the members must share the fleet (``n_drones``), which is what the callers of a
    mixture's config read (agents, spaces, model sizes)."""
    members = mixture_members(scenario)
    if members is not None:
        configs = [make_config(m, **overrides) for m in members]
        fleets = {c.n_drones for c in configs}
        if len(fleets) > 1:
            sizes = ", ".join(f"{m}: {c.n_drones}" for m, c in zip(members, configs))
            raise ConfigError(f"scenario {scenario!r}: the members must share n_drones; they have {sizes}")
        return configs[0]
    if scenario not in PRESETS:
        close = difflib.get_close_matches(str(scenario), PRESETS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown scenario {scenario!r}: allowed {', '.join(PRESETS)}.{hint}")
    return build_config(EnvConfig(), {**PRESETS[scenario], **overrides})

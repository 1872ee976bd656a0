"""A/B of one piece of the training fast path, in one process, as JSON lines.

    python benchmarks/train_ab.py manual_loss                        # 2 pairs of 30k-env-step MAPPO runs
    python benchmarks/train_ab.py scripted_update --per-iteration --env-steps 200000   # one paper-budget run
    python benchmarks/train_ab.py defer_values --pairs 3 --method cppo

Pieces (attributes of :class:`fv_sb3.marl.fast.FastOnPolicyMixin`, toggled on the model): ``flat_adam``,
``manual_mlp`` (off also turns off ``manual_loss``, ``defer_values`` and ``scripted_update``, which need it),
``manual_loss``, ``defer_values``, ``scripted_update``, ``flush_denormal``; and ``fast`` (the whole path).
``allocator`` measures what :func:`fv_sb3.runtime.keep_freed_memory` (glibc keeps freed memory in its heap)
saves against glibc's 128 KiB thresholds set explicitly (which also turns off glibc's adaptive threshold).

Default mode: each run builds the same model (paper defaults, seed 0, one torch thread), sets the piece on
or off and learns; runs alternate on, off, on, off... so the machine's drift hits both alike. Figures:
``ab_run`` per run (update and rollout seconds), ``ab_update_on_vs_off_ratio`` and
``ab_rollout_on_vs_off_ratio`` (median on / median off; < 1: the piece saves time) and
``ab_same_parameters`` (1 when every run learned bit for bit the same parameters).

``--per-iteration``: one run of ``--env-steps``; the piece is set before each PPO iteration (rollout then
update), off and on alternating after the first iteration (not timed: TorchScript compiles there). Both arms
see the same phase of the machine and of the training (some pieces save most late in a run). Figures:
``ab_iteration_off_vs_on_ratio`` (median iteration seconds off / on), ``ab_off_cost_share`` (what switching
the piece off adds to the run's wall-clock: mean iteration off / mean on - 1; the suite keeps a piece only
where this is at least 0.03 at the paper budget), the same for the rollout and the update alone, and
``ab_same_parameters`` (the toggled run against one with the piece always on).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import statistics
import time

import torch as th
from train_throughput import build, timed_learn  # this script's directory is on sys.path

from fv_sb3.cli import apply_tiny
from fv_sb3.runtime import _M_MMAP_THRESHOLD, _M_TRIM_THRESHOLD, configure_process, keep_freed_memory

PIECES = ("fast", "flat_adam", "manual_mlp", "manual_loss", "defer_values", "scripted_update", "flush_denormal")
SWITCHES = (*PIECES, "allocator")

_GLIBC_DEFAULT_BYTES = 128 * 1024


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 4), "unit": unit, **extra}), flush=True)


def set_allocator(keep_freed: bool) -> None:
    """glibc's thresholds: :func:`fv_sb3.runtime.keep_freed_memory` (on) or glibc's 128 KiB defaults (off)."""
    if keep_freed:
        keep_freed_memory()
        return
    mallopt = ctypes.CDLL("libc.so.6").mallopt
    mallopt(_M_MMAP_THRESHOLD, _GLIBC_DEFAULT_BYTES)
    mallopt(_M_TRIM_THRESHOLD, _GLIBC_DEFAULT_BYTES)


def set_switch(model, switch: str, on: bool) -> None:
    if switch == "allocator":
        set_allocator(on)
    elif switch == "flush_denormal":  # learn() sets the mode once: set it here for each iteration
        model.flush_denormal = on
        th.set_flush_denormal(on)
    else:
        setattr(model, switch, on)


def run(method: str, env_steps: int, switch: str, on: bool):
    """Rollout seconds, update seconds and the learned parameters of one run with ``switch`` set to ``on``."""
    model, env, n_agents = build(method, env_steps)
    if switch == "allocator":
        set_allocator(on)
    else:
        setattr(model, switch, on)
    wall, update_s = timed_learn(model, env, env_steps * n_agents)
    return wall - update_s, update_s, [p.detach().clone() for p in model.policy.parameters()]


def per_iteration(method: str, env_steps: int, switch: str) -> tuple[dict[bool, list[tuple[float, float]]], list]:
    """(rollout s, update s) of each iteration with ``switch`` on and off, alternating in one run; its parameters."""
    model, env, n_agents = build(method, env_steps)
    collect, update = model.collect_rollouts, model.train
    times: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    state = {"iteration": 0, "t0": 0.0, "rollout": 0.0}

    def timed_collect(*args, **kwargs):
        on = state["iteration"] % 2 == 0  # iteration 0 (untimed) on, then off, on, off...
        set_switch(model, switch, on)
        state["t0"] = time.perf_counter()
        out = collect(*args, **kwargs)
        state["rollout"] = time.perf_counter() - state["t0"]
        return out

    def timed_train() -> None:
        t = time.perf_counter()
        update()
        if state["iteration"]:
            times[state["iteration"] % 2 == 0].append((state["rollout"], time.perf_counter() - t))
        state["iteration"] += 1

    model.collect_rollouts, model.train = timed_collect, timed_train
    timed_learn(model, env, env_steps * n_agents)
    set_switch(model, switch, True)
    return times, [p.detach().clone() for p in model.policy.parameters()]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("switch", choices=SWITCHES, help="the piece toggled")
    p.add_argument("--pairs", type=int, default=2, help="pairs of runs (on, off)")
    p.add_argument("--env-steps", type=int, default=30_000, help="simulator steps of each run")
    p.add_argument("--method", default="mappo", choices=("mappo", "ippo", "cppo", "mappo_masked"), help="method trained")
    p.add_argument("--per-iteration", action="store_true", help="one run, the piece toggled before each PPO iteration")
    a = apply_tiny(p.parse_args())
    if a.pairs < 1:
        p.error(f"--pairs={a.pairs} must be >= 1")
    configure_process(torch_threads=1)  # the suite's worker settings
    if a.per_iteration:
        times, params = per_iteration(a.method, a.env_steps, a.switch)
        reference = run(a.method, a.env_steps, a.switch, True)[2]
        tag = dict(switch=a.switch, method=a.method, env_steps=a.env_steps, iterations=len(times[False]))
        total = {on: [r + u for r, u in times[on]] for on in (True, False)}
        emit("ab_iteration_off_vs_on_ratio", statistics.median(total[False]) / statistics.median(total[True]), "ratio", **tag)
        emit("ab_off_cost_share", statistics.mean(total[False]) / statistics.mean(total[True]) - 1, "share", **tag)
        for i, phase in enumerate(("rollout", "update")):
            off, on = (statistics.mean(x[i] for x in times[k]) for k in (False, True))
            emit(f"ab_{phase}_off_vs_on_ratio", off / on, "ratio", **tag)
        emit("ab_same_parameters", float(all(th.equal(x, y) for x, y in zip(params, reference, strict=True))), "bool", **tag)
        return
    runs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    learned = []
    for _ in range(a.pairs):
        for on in (True, False):
            rollout_s, update_s, params = run(a.method, a.env_steps, a.switch, on)
            runs[on].append((rollout_s, update_s))
            learned.append(params)
            emit("ab_run", update_s, "s", switch=a.switch, on=on, rollout_s=round(rollout_s, 3), method=a.method,
                 env_steps=a.env_steps)
    med = {on: [statistics.median(x[i] for x in runs[on]) for i in (0, 1)] for on in (True, False)}
    tag = dict(switch=a.switch, pairs=a.pairs, method=a.method, env_steps=a.env_steps)
    emit("ab_update_on_vs_off_ratio", med[True][1] / med[False][1], "ratio", **tag)
    emit("ab_rollout_on_vs_off_ratio", med[True][0] / med[False][0], "ratio", **tag)
    same = all(all(th.equal(x, y) for x, y in zip(learned[0], ps, strict=True)) for ps in learned[1:])
    emit("ab_same_parameters", float(same), "bool", **tag)


if __name__ == "__main__":
    main()

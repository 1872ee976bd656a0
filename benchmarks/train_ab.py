"""A/B of one speed switch of the training fast path, in one process, as JSON lines.

    python benchmarks/train_ab.py manual_mlp                  # 2 pairs of 30k-env-step MAPPO runs
    python benchmarks/train_ab.py manual_loss --pairs 3
    python benchmarks/train_ab.py defer_values --env-steps 20000 --method cppo

Each run builds the same model (paper defaults, seed 0, one torch thread), sets the switch on or
off, and learns; runs alternate on, off, on, off... so the machine's drift hits both alike. The
update phase (``train()``) and the rest (the rollout) are timed separately.
Switches (attributes of :class:`fv_sb3.algorithms.FastOnPolicyMixin` / ``GroupLRMixin``):
``fast``, ``flat_adam``, ``manual_mlp``, ``manual_loss``, ``scripted_update``, ``fused_adam``, ``defer_values``,
``batched_values``, ``flush_denormal``.
Figures: per run ``ab_run`` (update and rollout seconds); then ``ab_update_on_vs_off_ratio`` and
``ab_rollout_on_vs_off_ratio`` (median on / median off; < 1 means the switch saves time) and
``ab_same_parameters`` (1 when every run learned bit for bit the same parameters).

``--per-iteration`` instead trains one run of ``--env-steps`` and toggles the switch before each
PPO iteration's update (the first one not timed, then on, off, on, ...): both arms then see the same phase of the machine and of
the training (a switch of the update whose effect grows late in a run, such as ``fused_adam``,
whose kernel saves most where many of Adam's moments are zero). It prints
``ab_update_on_vs_off_ratio`` (median update time on / off, ``iterations`` per arm) and
``ab_same_parameters`` (the run against one with the switch always on).
"""

from __future__ import annotations

import argparse
import json
import statistics

SWITCHES = ("fast", "flat_adam", "manual_mlp", "manual_loss", "scripted_update", "fused_adam", "defer_values", "batched_values",
            "flush_denormal")


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 4), "unit": unit, **extra}), flush=True)


def run(method: str, env_steps: int, switch: str, on: bool):
    """Rollout seconds, update seconds and the learned parameters of one run with ``switch`` set to ``on``."""
    from train_throughput import build, timed_learn  # this script's directory is on sys.path

    model, env, n_agents = build(method, env_steps)
    setattr(model, switch, on)
    wall, update_s = timed_learn(model, env, env_steps * n_agents)
    return wall - update_s, update_s, [p.detach().clone() for p in model.policy.parameters()]


def per_iteration(method: str, env_steps: int, switch: str) -> tuple[list[float], list[float], list]:
    """Update seconds with ``switch`` on and off, alternating per PPO iteration in one run; its parameters."""
    import time

    from train_throughput import build, timed_learn

    model, env, n_agents = build(method, env_steps)
    original, times, calls = model.train, {True: [], False: []}, [0]

    def train() -> None:  # the first update (TorchScript's compilation, the kernel's check) is not counted
        on = calls[0] % 2 == 1
        setattr(model, switch, on)
        t = time.perf_counter()
        original()
        if calls[0]:
            times[on].append(time.perf_counter() - t)
        calls[0] += 1

    model.train = train
    timed_learn(model, env, env_steps * n_agents)
    return times[True], times[False], [p.detach().clone() for p in model.policy.parameters()]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("switch", choices=SWITCHES, help="the attribute toggled between runs")
    p.add_argument("--pairs", type=int, default=2, help="pairs of runs (on, off)")
    p.add_argument("--env-steps", type=int, default=30_000, help="simulator steps of each run")
    p.add_argument("--method", default="mappo", choices=("mappo", "ippo", "cppo", "mappo_masked"), help="method trained")
    p.add_argument("--per-iteration", action="store_true", help="one run, the switch toggled before each update")
    a = p.parse_args()
    if a.pairs < 1:
        p.error(f"--pairs={a.pairs} must be >= 1")
    import torch as th

    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=1)  # the suite's process settings, as its workers have them
    if a.per_iteration:
        on_s, off_s, params = per_iteration(a.method, a.env_steps, a.switch)
        reference = run(a.method, a.env_steps, a.switch, True)[2]
        tag = dict(switch=a.switch, method=a.method, env_steps=a.env_steps, iterations=len(off_s))
        emit("ab_update_on_vs_off_ratio", statistics.median(on_s) / statistics.median(off_s), "ratio", **tag)
        emit("ab_same_parameters", float(all(th.equal(x, y) for x, y in zip(params, reference, strict=True))), "bool", **tag)
        return
    times: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    learned = []
    for _ in range(a.pairs):
        for on in (True, False):
            rollout_s, update_s, params = run(a.method, a.env_steps, a.switch, on)
            times[on].append((rollout_s, update_s))
            learned.append(params)
            emit("ab_run", update_s, "s", switch=a.switch, on=on, rollout_s=round(rollout_s, 3), method=a.method,
                 env_steps=a.env_steps)
    med = {on: [statistics.median(x[i] for x in times[on]) for i in (0, 1)] for on in (True, False)}
    tag = dict(switch=a.switch, pairs=a.pairs, method=a.method, env_steps=a.env_steps)
    emit("ab_update_on_vs_off_ratio", med[True][1] / med[False][1], "ratio", **tag)
    emit("ab_rollout_on_vs_off_ratio", med[True][0] / med[False][0], "ratio", **tag)
    same = all(all(th.equal(x, y) for x, y in zip(learned[0], ps, strict=True)) for ps in learned[1:])
    emit("ab_same_parameters", float(same), "bool", **tag)


if __name__ == "__main__":
    main()

"""Where a PPO update's time goes, per minibatch, from torch's profiler, as JSON lines.

    python benchmarks/update_profile.py                     # MAPPO, paper defaults, 3 updates profiled
    python benchmarks/update_profile.py --updates 5 --warmup 10

Builds the MAPPO model of ``train_throughput.py`` (paper defaults, seed 0, one torch thread), trains
``--warmup`` PPO iterations (so that the Adam moments and the policy are those of a running
training), then profiles ``--updates`` calls of ``train()`` on the last rollout, with denormals
flushed as ``learn()`` does. Figures, each in ms per minibatch of the update:
``profile_update_ms`` (the profiled total, inflated by the profiler's own cost per op);
``profile_matmul_ms`` (``aten::mm`` and ``aten::addmm``, self time) and its share
``profile_matmul_share``; ``profile_fn_ms`` for the fast path's functions (``mlp_forward``,
``mlp_backward``, ``ppo_loss_grad``, ``clip_grad_norm_flat`` and ``adam_foreach``: their total,
children included); ``profile_op_ms`` for the costliest aten ops (self time). For scale, the same
work in a tight loop: ``tight_gemm_256_gflops`` (one 256 x 256 x 256 product) and
``tight_adam_sqrt_ms`` (Adam's ``_foreach_sqrt`` over both groups' buffers).
"""

from __future__ import annotations

import argparse
import json

from fv_sb3.cli import apply_tiny

FUNCTIONS = ("mlp_forward", "mlp_backward", "ppo_loss_grad", "clip_grad_norm_flat", "adam_foreach")
"""The fast path's functions (:mod:`fv_sb3.marl.fast.scripted`)."""


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 4), "unit": unit, **extra}), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--warmup", type=int, default=3, help="PPO iterations trained before profiling (>= 1)")
    p.add_argument("--updates", type=int, default=3, help="train() calls profiled (>= 1)")
    p.add_argument("--top", type=int, default=10, help="aten ops listed (>= 1)")
    a = apply_tiny(p.parse_args())
    for k in ("warmup", "updates", "top"):
        if getattr(a, k) < 1:
            p.error(f"--{k}={getattr(a, k)} must be an integer >= 1")
    import torch as th
    from torch.profiler import ProfilerActivity, profile
    from train_throughput import build  # this script's directory is on sys.path

    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=1)  # the suite's process settings, as its workers have them
    model, env, n_agents = build("mappo", 1)
    rollout = model.n_steps * env.num_envs
    model.learn(a.warmup * rollout)
    env.close()
    minibatches = a.updates * model.n_epochs * -(-rollout // model.batch_size)
    th.set_flush_denormal(True)
    try:
        model.train()  # compiles the scripted epoch outside the profile
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(a.updates):
                model.train()
        # the same work in a tight loop, for scale: one 256^3 product, and Adam's sqrt of the moments
        x, y = th.randn(256, 256), th.randn(256, 256)
        gemm_s = _tight(lambda: th.mm(x, y))
        moments = [fg["exp_avg_sq"].clone() for fg in model.__dict__["_flat_adam_driver"]._groups]
        sqrt_s = _tight(lambda: th._foreach_sqrt(moments))
    finally:
        th.set_flush_denormal(False)
    events = {e.key: e for e in prof.key_averages()}

    def ms(us: float) -> float:
        return us / 1e3 / minibatches

    tag = dict(updates=a.updates, minibatches=minibatches, batch_size=model.batch_size, torch_threads=1)
    total = sum(e.self_cpu_time_total for e in events.values())
    matmul = sum(events[k].self_cpu_time_total for k in ("aten::mm", "aten::addmm") if k in events)
    emit("profile_update_ms", ms(total), "ms/minibatch", **tag)
    emit("profile_matmul_ms", ms(matmul), "ms/minibatch", **tag)
    emit("profile_matmul_share", matmul / total, "ratio", **tag)
    for fn in FUNCTIONS:
        if fn in events:
            emit("profile_fn_ms", ms(events[fn].cpu_time_total), "ms/minibatch", function=fn, **tag)
    ops = sorted((e for e in events.values() if e.key.startswith("aten::")), key=lambda e: -e.self_cpu_time_total)
    for e in ops[: a.top]:
        emit("profile_op_ms", ms(e.self_cpu_time_total), "ms/minibatch", op=e.key, calls_per_minibatch=round(e.count / minibatches, 2),
             **tag)
    emit("tight_gemm_256_gflops", 2 * 256**3 / gemm_s / 1e9, "GFLOPS", torch_threads=1)
    emit("tight_adam_sqrt_ms", sqrt_s * 1e3, "ms/call", torch_threads=1)


def _tight(fn, repeats: int = 5, calls: int = 200) -> float:
    """Median seconds per call of ``fn`` in a loop of ``calls``."""
    import statistics
    import time

    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t) / calls)
    return statistics.median(times)


if __name__ == "__main__":
    main()

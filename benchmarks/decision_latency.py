"""Per-decision latency of one drone's MAPPO actor on three runtimes, as JSON lines.

    python benchmarks/decision_latency.py                        # an untrained MAPPO actor of the YAML's sizes
    python benchmarks/decision_latency.py --model runs/mappo_s0/final_model.zip --n 50000

One decision is one drone choosing its action: its 16 local features in, the logits of its actor
(batch 1), the most likely action out. Runtimes, all on one thread:

- ``numpy``: :class:`fv_sb3.deploy.actor.DroneActor` (the actor's weights as numpy arrays, float64);
- ``torch``: the actor's layers (:func:`fv_sb3.deploy.onnx_export.actor_module`) under ``torch.no_grad()``,
  ``torch.set_num_threads(1)``;
- ``onnxruntime``: the exported actor file (:func:`fv_sb3.deploy.onnx_export.export_bytes`) in an ONNX Runtime
  session with one intra-op and one inter-op thread (:func:`fv_sb3.deploy.onnx_policy.make_session`).

Each runtime is warmed up, then timed call by call with ``time.perf_counter_ns`` over ``--n`` calls,
the runtimes taking turns in blocks of 1,000 calls so that a busy moment of the machine hits all of
them. The observations are the local features of one held-out episode, cycled. Output:

- ``{"name": "decision_latency_us", "runtime": ..., "p50": ..., "p99": ..., "mean": ..., "n": ...}``
  per runtime, in microseconds;
- ``{"name": "actor_size", "bytes": ..., "parameters": ..., "flops_per_decision": ...}``: the ONNX
  file's size, the actor's parameters (weights and biases), and its floating-point operations per
  decision: ``2 * in * out + out`` per linear layer (a multiply and an add per weight, then the bias),
  ReLUs and the argmax not counted (comparisons).

Latency does not depend on the weights' values, so the default actor is a freshly built, untrained
MAPPO policy with the hidden sizes of ``fv_sb3/marl/hyperparams/mappo.yml`` (the paper's [128, 128]).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch as th

from fv_sb3.cli import ShortUsageParser, apply_tiny
from fv_sb3.deploy.actor import DroneActor
from fv_sb3.deploy.onnx_export import ExportError, actor_module, export_bytes, saved_method
from fv_sb3.env import make_config, parallel_env
from fv_sb3.env.layout import EVAL_SEED_BASE, ctde_obs_dim

BLOCK = 1_000
"""calls per turn of one runtime"""
PROG = "decision_latency.py"


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=None, help="a saved mappo or ippo model PATH.zip (default: an untrained MAPPO actor)")
    p.add_argument("--n", type=int, default=10_000, help="timed decisions per runtime (default: 10000)")
    p.add_argument("--warmup", type=int, default=500, help="untimed decisions per runtime first (default: 500)")
    return p


def untrained_mappo_policy():
    """A freshly built MAPPO policy for the ``network_aware`` fleet, sizes from the method's YAML."""
    from gymnasium import spaces

    from fv_sb3.marl.hyperparams import load_hyperparams
    from fv_sb3.marl.policies import CTDEActorCriticPolicy

    hp = load_hyperparams("mappo", "network_aware")
    n = make_config("network_aware").n_drones
    obs_space = spaces.Box(-np.inf, np.inf, (ctde_obs_dim(n),), np.float32)
    return CTDEActorCriticPolicy(obs_space, spaces.Discrete(3), lambda _: hp.actor_lr, ctde_mode="mappo",
                                 actor_net=hp.actor_net, critic_net=hp.critic_net)


def held_out_observations(seed: int = EVAL_SEED_BASE, max_rows: int = 4_096) -> np.ndarray:
    """The drones' local features along one episode of ``network_aware`` (random actions, seeded)."""
    env = parallel_env(scenario="network_aware", obs_layout="local")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows: list[np.ndarray] = []
    while env.agents and len(rows) < max_rows:
        rows.extend(obs.values())
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
    env.close()
    return np.ascontiguousarray(np.stack(rows), dtype=np.float32)


def actor_size(module: th.nn.Module, onnx_bytes: int) -> dict:
    linears = [m for m in module.modules() if isinstance(m, th.nn.Linear)]
    params = sum(p.numel() for m in linears for p in m.parameters())
    flops = sum(2 * m.in_features * m.out_features + m.out_features for m in linears)
    sizes = [linears[0].in_features, *(m.out_features for m in linears)]
    return {"name": "actor_size", "bytes": onnx_bytes, "parameters": int(params), "flops_per_decision": int(flops),
            "layers": sizes}


def time_runtimes(deciders: dict[str, Callable[[np.ndarray], int]], obs: np.ndarray, n: int, warmup: int
                  ) -> dict[str, np.ndarray]:
    """Latency in ns of each call, per runtime, taking turns in blocks of :data:`BLOCK` calls."""
    rows = len(obs)
    for decide in deciders.values():
        for k in range(warmup):
            decide(obs[k % rows])
    out = {name: np.empty(n, np.int64) for name in deciders}
    clock = time.perf_counter_ns
    for start in range(0, n, BLOCK):
        stop = min(n, start + BLOCK)
        for name, decide in deciders.items():
            times = out[name]
            for k in range(start, stop):
                o = obs[k % rows]
                t0 = clock()
                decide(o)
                times[k] = clock() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    args = apply_tiny(build_parser().parse_args(argv))
    if args.n < 10:
        return _fail(f"--n {args.n} must be >= 10 (the p99 needs at least 10 calls)")
    if args.warmup < 0:
        return _fail(f"--warmup {args.warmup} must be >= 0")
    if args.model is not None:
        try:
            method = saved_method(args.model)
        except (FileNotFoundError, ExportError) as exc:
            return _fail(f"--model: {exc}")
        if method not in ("mappo", "ippo"):
            return _fail(f"--model {args.model} is a {method} model; the benchmark times the feed-forward actor of "
                         "a mappo or ippo model (the one DroneActor runs)")
    try:
        from fv_sb3.deploy.onnx_policy import make_session
    except ImportError as exc:
        return _fail(str(exc))

    th.set_num_threads(1)
    if args.model is not None:
        from fv_sb3.marl.saved_models import load_model

        policy = load_model(args.model).policy
    else:
        policy = untrained_mappo_policy()
    module = actor_module(policy)
    data = export_bytes(policy)
    obs = held_out_observations()

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "actor.onnx"
        path.write_bytes(data)
        session = make_session(path)
        numpy_actor = DroneActor.from_model(policy, deterministic=True)

        def torch_decide(o: np.ndarray) -> int:
            return int(module(th.from_numpy(o).unsqueeze(0)).argmax())

        def onnx_decide(o: np.ndarray) -> int:
            return int(session.run(["logits"], {"obs": o[None]})[0].argmax())

        deciders = {"numpy": numpy_actor.act, "torch": torch_decide, "onnxruntime": onnx_decide}
        with th.no_grad():
            # the file and the torch layers (both float32) are the same actor: same action on every observation
            if [torch_decide(o) for o in obs] != [onnx_decide(o) for o in obs]:
                print(f"{PROG}: error: ONNX Runtime and torch disagree on the actions of the same actor", file=sys.stderr)
                return 1
            times = time_runtimes(deciders, obs, args.n, args.warmup)
    for name, ns in times.items():
        us = ns / 1_000.0
        print(json.dumps({"name": "decision_latency_us", "runtime": name, "p50": round(float(np.percentile(us, 50)), 2),
                          "p99": round(float(np.percentile(us, 99)), 2), "mean": round(float(us.mean()), 2),
                          "n": int(args.n), "batch": 1, "threads": 1}), flush=True)
    print(json.dumps(actor_size(module, len(data))), flush=True)
    return 0


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())

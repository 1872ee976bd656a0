"""Evaluate heuristics, saved models, exported actors or a policy of your own and print the KPI table.

Episode ``i`` runs on env seed ``seed + i``; KPIs come from the env's infos only. Each policy's protocol is
Table III's (:func:`fv_sb3.evaluation.protocol.protocol_for`; a line names it): saved models and exported actors
10 episodes from env seed 10 000, the others 30 from 42; ``--protocol``, ``--episodes``, ``--seed`` change it::

    python experiments/evaluate.py --policy all --scenario network_aware
    python experiments/evaluate.py --policy mmde --episodes 30 --seed 42 --json runs/mmde.json
    python experiments/evaluate.py --policy runs/mappo_s0/final_model.zip --deterministic    # or an actor PATH.onnx
    python experiments/evaluate.py --policy onboard --set edge_busy_prob=0.3 --env.n_drones 8
    PYTHONPATH=. python experiments/evaluate.py --policy my_policies:EdgeFirst,mmde
    python experiments/evaluate.py --policy planner,oracle,mmde --planner-horizon 40 --planner-weight 0.5

A policy of your own is ``package.module:Name``: a class or factory importable from ``PYTHONPATH``,
called with no arguments, building an object with ``obs_layout``, ``reset(env, seed=None)`` and
``act(observations)`` (the protocol of :mod:`fv_sb3.evaluation.heuristics`). Every option is checked before the
first episode, ``--json`` included.

A saved model is evaluated on the env it was trained on (its scenario and env options, its fleet
size; not its reward coefficients: KPIs use the default reward) unless ``--scenario`` / ``--set`` /
``--env.*`` say otherwise; a MAPPO or IPPO actor runs on any fleet size (a line says so), a model
reading the CTDE observation (CPPO, masked, LSTM) only on its own (else exit 2 before any episode).

``planner`` and ``oracle`` are the planning references (:mod:`fv_sb3.evaluation.planner`): they plan on copies of
the env with ``--planner-horizon`` steps of MMDE rollouts and the ``--planner-objective`` (``kpi``: completion points
minus ``--planner-weight`` x battery points; ``reward``: the Table II reward); a line reports their cost per decision.

``--json`` writes the KPI dict of :func:`fv_sb3.evaluation.protocol.evaluate` for one policy, or ``{name: KPI dict}`` for several.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fv_sb3.cli import (
    ShortUsageParser,
    add_dataclass_args,
    apply_tiny,
    dataclass_from_namespace,
    explicit_dests,
    output_file_problem,
)
from fv_sb3.deploy.model_policy import evaluation_env, policy_from_model
from fv_sb3.deploy.onnx_policy import OnnxPolicy, check_actor_file
from fv_sb3.env import list_presets, make_config
from fv_sb3.env.config import ConfigError, add_env_args
from fv_sb3.env.layout import ACTIONS
from fv_sb3.env.scenario_file import is_scenario_file, scenario_from_args
from fv_sb3.evaluation.heuristics import HEURISTICS, make_policy
from fv_sb3.evaluation.planner import PLANNERS, PlannerSettings, make_planner
from fv_sb3.evaluation.policy_spec import is_policy_spec, load_policy_spec
from fv_sb3.evaluation.protocol import PROTOCOLS, Protocol, evaluate, protocol_for
from fv_sb3.io import atomic_write_json
from fv_sb3.lifecycle import ignore_interrupts
from fv_sb3.marl.saved_models import ModelEnv, load_model, model_env


@dataclass
class Args:
    policy: str = "all"
    """what to evaluate, comma-separated: a heuristic (HEURISTICS), `all` (every heuristic), a saved model
    `PATH.zip` (experiments/train.py's final_model.zip), an exported actor `PATH.onnx` (experiments/export.py), or a policy of
    your own `package.module:Name` (a class or factory importable from PYTHONPATH)"""
    scenario: str = "network_aware"
    """env preset to evaluate on, or a scenario file NAME.yml (a preset plus overrides, docs/extend.md)"""
    protocol: str = "auto"
    """auto: each policy's own, as in Table III (saved models and exported actors: learned, heuristics and your own: heuristic);
    learned: 10 episodes on env seeds 10000 + i; heuristic: 30 episodes on env seeds 42 + i"""
    episodes: int | None = None
    """number of evaluation episodes (default: the protocol's, 10 learned, 30 heuristic)"""
    seed: int | None = None
    """env seed of the first episode; episode i runs on seed + i (default: the protocol's, 10000 learned, 42 heuristic)"""
    json: str | None = None
    """write the KPIs to this JSON file"""
    deterministic: bool = False
    """saved models: act with the most likely action instead of sampling"""
    progress: bool = False
    """show a progress bar over episodes"""
    planner_horizon: int = PlannerSettings.horizon
    """planner, oracle: steps each rollout plays"""
    planner_objective: str = PlannerSettings.objective
    """planner, oracle: what a rollout scores, kpi (completion points - weight x battery points) or reward (Table II)"""
    planner_weight: float = PlannerSettings.weight
    """planner, oracle with --planner-objective kpi: battery points one completion point is worth"""
    planner_samples: int = PlannerSettings.samples
    """planner: draws of the future per decision"""


def build_parser() -> argparse.ArgumentParser:
    """Argparse parser built from :class:`Args`, plus every env option (``fv_sb3.env.config``); errors print
    a short usage."""
    parser = ShortUsageParser(
        description=__doc__.split("\n\n")[0],
        usage="%(prog)s [--policy HEURISTIC|all|PATH.zip|PATH.onnx|module:Name[,...]] [--scenario NAME] "
        "[--protocol auto|learned|heuristic] [--episodes N] [--seed S] [--json FILE] [--deterministic] "
        "[--set KEY=VALUE ...] [--env.OPTION VALUE ...] (see --help)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_dataclass_args(parser, Args)
    policy = next(a for a in parser._actions if a.dest == "policy")
    policy.help = str(policy.help).replace("(HEURISTICS)", f"({', '.join(HEURISTICS)})")
    add_env_args(parser)
    return parser


def resolve_policies(spec: str) -> list[str]:
    """Expand ``--policy`` into a list of heuristic names and model paths; raise ValueError if invalid."""
    names: list[str] = []
    for item in (s.strip() for s in spec.split(",")):
        if item == "all":
            names.extend(HEURISTICS)
        elif item in HEURISTICS or item in PLANNERS:
            names.append(item)
        elif item.endswith(".zip"):
            if not Path(item).is_file():
                raise ValueError(f"--policy {item!r}: saved model file not found")
            names.append(item)
        elif item.endswith(".onnx"):  # an exported actor (experiments/export.py)
            try:
                check_actor_file(item)
            except (ValueError, ImportError) as exc:
                raise ValueError(f"--policy {item!r}: {exc}") from exc
            names.append(item)
        elif is_policy_spec(item):
            load_policy_spec(item)  # imported and built once now: a bad spec stops before any episode
            names.append(item)
        else:
            raise ValueError(
                f"--policy {item!r} is not a known policy; allowed: {', '.join(HEURISTICS + PLANNERS)}, all, "
                "a saved model PATH.zip, an exported actor PATH.onnx, or a policy of your own package.module:Name "
                "(comma-separate several)"
            )
    return list(dict.fromkeys(names))


def load_policy(name: str, args: Args, models: dict[str, Any] | None = None) -> Any:
    """A heuristic by name, a policy of the user's own, an exported actor, or a saved model through
    ``fv_sb3.deploy.model_policy.policy_from_model`` (``models``: those loaded by :func:`load_models`)."""
    if models and name in models:
        loaded = models[name]
        if name.endswith(".onnx"):
            return loaded
        return policy_from_model(loaded, deterministic=args.deterministic)
    if name.endswith(".onnx"):
        return OnnxPolicy(name, deterministic=args.deterministic)
    if is_policy_spec(name) and not name.endswith(".zip"):
        return load_policy_spec(name).build()
    if name in PLANNERS:
        return make_planner(name, planner_settings(args))
    if not name.endswith(".zip"):  # a heuristic, seeded with its first episode's seed
        return make_policy(name, seed=protocol_of(name, args)[2] if hasattr(args, "protocol") else args.seed)
    return policy_from_model(name, deterministic=args.deterministic)


def planner_settings(args: Args) -> PlannerSettings:
    """The planning references' settings from the ``--planner-*`` options."""
    return PlannerSettings(horizon=args.planner_horizon, objective=args.planner_objective, weight=args.planner_weight,
                           samples=args.planner_samples)


def load_models(policies: list[str], args: Args) -> tuple[dict[str, Any], dict[str, Any]]:
    """The saved models (``.zip``) and exported actors (``.onnx``) among ``policies``, loaded, and the env
    settings each carries (:class:`fv_sb3.marl.saved_models.ModelEnv`); a bad file raises ValueError naming it."""
    loaded: dict[str, Any] = {}
    envs: dict[str, Any] = {}
    for name in policies:
        if name.endswith(".zip"):
            loaded[name] = load_model(name)
            envs[name] = model_env(loaded[name])
        elif name.endswith(".onnx"):  # an exported actor reads the drone's local features: any fleet size
            actor = loaded[name] = OnnxPolicy(name, deterministic=args.deterministic)
            scenario = actor.scenario or args.scenario
            envs[name] = ModelEnv(actor.method, scenario, dict(actor.env_overrides),
                                  make_config(scenario, **actor.env_overrides).n_drones, "local")
    return loaded, envs


def protocol_of(name: str, args: Args) -> tuple[Protocol, int, int]:
    """``name``'s protocol (:func:`fv_sb3.evaluation.protocol.protocol_for`), its episodes and first seed."""
    proto = protocol_for(name, args.protocol)
    return proto, args.episodes or proto.episodes, proto.seed if args.seed is None else args.seed


def _fmt_actions(shares: dict[str, float]) -> str:
    return "/".join(f"{shares[a]:.0f}" for a in ACTIONS)


def print_table(results: dict[str, dict[str, Any]], scenario: str, episodes: int, seed: int) -> None:
    """One row per policy; latency in steps, percentages 0-100."""
    columns = [
        ("policy", lambda n, r: n),
        ("completion %", lambda n, r: f"{r['completion_rate']:.2f}"),
        ("on-time %", lambda n, r: f"{r['on_time_rate']:.2f}"),
        ("episode reward", lambda n, r: f"{r['episode_reward_mean']:.2f} ± {r['episode_reward_std']:.2f}"),
        ("battery %", lambda n, r: f"{r['battery_usage']:.1f}"),
        ("mean latency", lambda n, r: f"{r['mean_latency']:.2f}"),
        ("true median lat.", lambda n, r: f"{r['true_median_latency']:.2f}"),
        ("length", lambda n, r: f"{r['episode_length_mean']:.1f}"),
        ("actions L/E/C %", lambda n, r: _fmt_actions(r["actions"])),
        ("decisions L/E/C %", lambda n, r: _fmt_actions(r["decision_actions"])),
    ]
    title = f"{scenario}: {episodes} episodes, seeds {seed}..{seed + episodes - 1}"
    rows = [[fmt(name, r) for _, fmt in columns] for name, r in results.items()]
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # plain text fallback
        widths = [max(len(c[0]), *(len(row[i]) for row in rows)) for i, c in enumerate(columns)]
        print(title)
        print("  ".join(c[0].ljust(w) for c, w in zip(columns, widths, strict=False)))
        for row in rows:
            print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=False)))
        return
    table = Table(title=title, caption="mean latency: mean of per-episode means (the release's 'median' "
                  "column); actions over all drone-steps, decisions over non-empty queues")
    for i, (name, _) in enumerate(columns):
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    Console(width=200).print(table)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = apply_tiny(dataclass_from_namespace(Args, ns))
    # Validate everything before any work starts.
    presets = list_presets()
    if args.scenario not in presets and not is_scenario_file(args.scenario):
        parser.error(f"--scenario {args.scenario!r} is not a known preset; allowed: {', '.join(presets)}, "
                     "or a scenario file NAME.yml")
    if args.protocol not in ("auto", *PROTOCOLS):
        parser.error(f"--protocol {args.protocol!r} is not allowed; allowed: auto, {', '.join(PROTOCOLS)}")
    if args.episodes is not None and args.episodes < 1:
        parser.error(f"--episodes {args.episodes} must be >= 1")
    problem = output_file_problem(args.json) if args.json else None
    if problem:
        parser.error(f"--json {args.json!r} {problem}; allowed: a file path in a folder this user can write in")
    try:
        policies = resolve_policies(args.policy)
    except ValueError as exc:
        parser.error(str(exc))
    problem = planner_settings(args).problem()
    if problem:
        parser.error(f"--planner-{problem}")
    try:
        sc = scenario_from_args(ns)  # a preset or a scenario file, then --env-config, --set, --env.*
        args.scenario, overrides = sc.preset, dict(sc.overrides)
        # a saved model is evaluated on the env it was trained on, unless the command line says otherwise
        models, model_envs = load_models(policies, args)
        envs: dict[str, tuple[str, dict[str, Any]]] = {}
        notes = []
        if model_envs:
            explicit_scenario = args.scenario if "scenario" in explicit_dests(parser, argv) else None
            for name, menv in model_envs.items():
                scenario, env_overrides, note = evaluation_env(menv, explicit_scenario, overrides, name=name)
                envs[name] = (scenario, env_overrides)
                notes += [note] if note else []
            if len({repr(e) for e in envs.values()}) == 1:  # the heuristics beside them on the models' env
                args.scenario, overrides = next(iter(envs.values()))
    except (ConfigError, ValueError) as exc:
        parser.error(str(exc))
    for note in notes:
        print(note)
    groups: dict[tuple[int, int], list[str]] = {}
    for name in policies:
        proto, episodes, seed = protocol_of(name, args)
        groups.setdefault((episodes, seed), []).append(name)
        actions = "" if proto.name == "heuristic" else ", most likely actions" if args.deterministic else ", sampled actions"
        print(f"{name}: {proto.describe(episodes, seed)}{actions}")
    results: dict[str, dict[str, Any]] = {}
    for name in policies:
        policy = load_policy(name, args, models)
        scenario, env_overrides = envs.get(name, (args.scenario, overrides))
        proto, episodes, seed = protocol_of(name, args)
        start = time.perf_counter()
        results[name] = evaluate(policy, scenario=scenario, episodes=episodes, seed=seed, env_overrides=env_overrides,
                                 progress=args.progress)
        results[name].update(policy=name, protocol=proto.name, wall_time_s=round(time.perf_counter() - start, 3))
        if name in PLANNERS:
            plan = results[name]["planning"] = policy.record()
            print(f"{name}: {plan['decisions']} decisions, {plan['ms_per_decision']:.2f} ms and "
                  f"{plan['rollouts_per_decision']:.2f} rollouts of {plan['horizon']} steps per decision")
    for (episodes, seed), names in groups.items():  # one table per protocol
        scenarios = sorted({results[n].get("scenario", args.scenario) for n in names})
        print_table({n: results[n] for n in names}, ", ".join(scenarios), episodes, seed)
    if args.json:
        payload = next(iter(results.values())) if len(results) == 1 else results
        atomic_write_json(args.json, payload)
        print(f"wrote {Path(args.json)}")
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

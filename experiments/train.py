"""Train MAPPO, Single-Agent PPO (ippo), Centralized PPO (cppo) or an sb3-contrib variant on FieldVision.

    python experiments/train.py --method mappo --scenario network_aware --env-steps 200000 --seed 0 --run-dir runs/mappo_s0
    python experiments/train.py --resume --run-dir runs/mappo_s0          # continue an interrupted run
    tensorboard --logdir runs                                              # kpi/*, eval/*, train/*, rollout/*

Counting: --env-steps counts simulator steps (every drone of one env copy acts once), summed over the
--n-envs copies. SB3 counts one timestep per drone slot, so SB3's total_timesteps = env_steps x N
(N drones; 4 by default: the paper's 200k env steps are 800k SB3 timesteps), rounded up to whole
rollouts of n_envs x N x n_steps.

Hyperparameters: fv_sb3/hyperparams/<method>.yml (the paper's Section V-D defaults: 8 envs x 128
steps, batch 256, 4 epochs, gamma 0.99, GAE 0.95, clip 0.2, entropy 0.02, value coef 0.5, grad norm
0.5, actor/critic lr 3e-4/5e-4); --hyperparams FILE replaces it, --hp KEY=VALUE overrides one key.
Ctrl-C saves a checkpoint first; --resume continues from the newest one.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass

import yaml

from fv_sb3.cli import add_dataclass_args, dataclass_from_namespace, settings_from
from fv_sb3.train import TrainConfig


@dataclass
class Args(TrainConfig):
    """The command line: :class:`fv_sb3.train.TrainConfig`'s options (defined there), then this script's own."""

    hp: list[str] = dataclasses.field(default_factory=list)
    """override one hyperparameter, repeatable, e.g. --hp n_epochs=10 --hp normalize_value=true"""
    resume: bool = False
    """continue the run in --run-dir from its newest checkpoint (other flags: only --env-steps, --progress-bar apply)"""
    no_progress_bar: bool = False
    """hide the progress bar"""


NOT_FLAGS = ("env_overrides", "hyperparams", "final_eval", "device", "fast", "progress_bar", "tensorboard")
"""TrainConfig fields without a flag: --set / --env.* give env_overrides, --hp the hyperparameters."""
FLAGS = {"hyperparams_file": "--hyperparams"}


def build_parser() -> argparse.ArgumentParser:
    from fv_sb3.env.config import add_env_args

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_dataclass_args(parser, Args, append=("hp",), exclude=NOT_FLAGS, rename=FLAGS)
    add_env_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = dataclass_from_namespace(Args, ns)

    from fv_sb3.env.config import ConfigError, env_overrides_from_args
    from fv_sb3.train import resume, train, validate_config

    command = [sys.executable, *sys.argv] if argv is None else ["experiments/train.py", *argv]
    if args.resume:
        if args.run_dir is None:
            parser.error("--resume needs --run-dir DIR (the run folder to continue)")
        changes = {"progress_bar": not args.no_progress_bar}
        if args.env_steps is not None:
            changes["env_steps"] = args.env_steps
        try:
            result = resume(args.run_dir, **changes)
        except (FileNotFoundError, ValueError) as exc:
            parser.error(str(exc))
        return _report(result)

    # ---- every option validated before any work starts ----
    hp_over: dict = {}
    for item in args.hp:
        if "=" not in item:
            parser.error(f"--hp {item!r}: expected KEY=VALUE, e.g. --hp n_epochs=10")
        k, v = item.split("=", 1)
        hp_over[k.strip()] = yaml.safe_load(v)
    try:
        cfg = settings_from(TrainConfig, args, env_overrides=env_overrides_from_args(ns), hyperparams=hp_over,
                            progress_bar=not args.no_progress_bar)
        validate_config(cfg)
    except (ValueError, ConfigError, FileNotFoundError) as exc:
        parser.error(str(exc))

    # ---- train ----
    result = train(cfg, command=command)
    return _report(result)


def _report(result: dict) -> int:
    print(f"{result['status']}: {result['env_steps']} env steps ({result['timesteps']} SB3 timesteps) "
          f"in {result['wall_s']:.1f} s; run folder {result['run_dir']}")
    fe = result.get("final_eval")
    if fe:
        print(f"held-out evaluation ({fe['episodes']} episodes from seed {fe['seed']}, sampled actions): "
              f"episode reward {fe['episode_reward_mean']:.1f} +- {fe['episode_reward_std']:.1f}, "
              f"completion {fe['completion_rate']:.1f}%, battery {fe['battery_usage']:.1f}%, "
              f"mean latency {fe['mean_latency']:.2f}")
    return 130 if result["status"] == "interrupted" else 0


if __name__ == "__main__":
    sys.exit(main())

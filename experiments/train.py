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

from fv_sb3.cli import add_dataclass_args, dataclass_from_namespace


@dataclass
class Args:
    method: str = "mappo"
    """mappo | ippo (the paper's Single-Agent PPO) | cppo (Centralized PPO, upper bound) | mappo_masked | mappo_lstm"""
    scenario: str = "network_aware"
    """env preset (see fv_sb3.env.list_presets())"""
    env_steps: int | None = None
    """simulator steps summed over env copies (default: the YAML's, 200000); SB3 timesteps = env_steps x N drones"""
    seed: int = 0
    """run seed; training env seeds are 1e9*(seed+1) + 1e6*copy + episode, held-out eval seeds 10000+i"""
    run_dir: str | None = None
    """run folder (config, command, versions, TensorBoard, checkpoints, final model); default runs/<method>_<scenario>_s<seed>_<time>"""
    n_envs: int | None = None
    """env copies (default: the YAML's, 8); each gives N drone slots"""
    reward_mode: str | None = None
    """team | own (default: own for ippo, team for the others)"""
    hyperparams: str | None = None
    """YAML file replacing fv_sb3/hyperparams/<method>.yml (same format: a default: block, optional per-scenario blocks)"""
    hp: list[str] = dataclasses.field(default_factory=list)
    """override one hyperparameter, repeatable, e.g. --hp n_epochs=10 --hp normalize_value=true"""
    eval_freq: int = 20_000
    """simulator steps between held-out evaluations (0: none during training)"""
    eval_episodes: int = 10
    """episodes per held-out evaluation (seeds eval_seed_base + i)"""
    eval_seed_base: int = 10_000
    """first held-out evaluation seed (must stay below 1e9, where training seeds start)"""
    checkpoint_freq: int = 50_000
    """simulator steps between checkpoints (0: only on Ctrl-C)"""
    backend: str = "native"
    """VecEnv backend: native (thin loop, faster) | supersuit"""
    torch_threads: int = 1
    """torch threads of this process"""
    resume: bool = False
    """continue the run in --run-dir from its newest checkpoint (other flags: only --env-steps, --progress-bar apply)"""
    no_progress_bar: bool = False
    """hide the progress bar"""
    verbose: int = 0
    """SB3 verbosity (1: print the logger's tables)"""


def build_parser() -> argparse.ArgumentParser:
    from fv_sb3.env.config import add_env_args

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_dataclass_args(parser, Args, append=("hp",))
    add_env_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = dataclass_from_namespace(Args, ns)

    from fv_sb3.runtime import keep_freed_memory

    keep_freed_memory()  # this process is the suite's: see fv_sb3.runtime

    from fv_sb3.env.config import ConfigError, env_overrides_from_args
    from fv_sb3.train import TrainConfig, resume, train, validate_config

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
        cfg = TrainConfig(
            method=args.method, scenario=args.scenario, env_steps=args.env_steps, seed=args.seed,
            run_dir=args.run_dir, n_envs=args.n_envs, env_overrides=env_overrides_from_args(ns),
            reward_mode=args.reward_mode, hyperparams=hp_over, hyperparams_file=args.hyperparams,
            eval_freq=args.eval_freq, eval_episodes=args.eval_episodes, eval_seed_base=args.eval_seed_base,
            checkpoint_freq=args.checkpoint_freq, backend=args.backend, torch_threads=args.torch_threads,
            progress_bar=not args.no_progress_bar, verbose=args.verbose,
        )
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

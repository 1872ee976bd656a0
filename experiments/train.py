"""Train MAPPO, Single-Agent PPO (ippo), Centralized PPO (cppo) or an sb3-contrib variant on FieldVision.

    python experiments/train.py --method mappo --scenario network_aware --env-steps 200000 --seed 0 --run-dir runs/mappo_s0
    python experiments/train.py --resume --run-dir runs/mappo_s0          # continue a stopped or killed run
    tensorboard --logdir runs                                              # kpi/*, eval/*, train/*, rollout/*

Counting: --env-steps counts simulator steps (every drone of one env copy acts once), summed over the
--n-envs copies. SB3 counts one timestep per drone slot, so SB3's total_timesteps = env_steps x N
(N drones; 4 by default: the paper's 200k env steps are 800k SB3 timesteps), rounded up to whole
rollouts of n_envs x N x n_steps.

Hyperparameters: fv_sb3/marl/hyperparams/<method>.yml (the paper's Section V-D defaults: 8 envs x 128
steps, batch 256, 4 epochs, gamma 0.99, GAE 0.95, clip 0.2, entropy 0.02, value coef 0.5, grad norm
0.5, actor/critic lr 3e-4/5e-4); --hyperparams FILE replaces it, --hp KEY=VALUE overrides one key.
Checkpoints: checkpoints/model_<env_steps>_env_steps.zip every --checkpoint-freq env steps. Ctrl-C
stops at the end of the current PPO iteration with a checkpoint (a second Ctrl-C stops at once); a
run stopped either way, or killed, continues with --resume exactly as if it had never stopped (the
same parameters, eval.csv and progress.csv). A finished run is left as it is; --resume --env-steps N
--extend trains it further.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import dataclass

import yaml

from fv_sb3.machine import apply_math_mode, mode_problem

apply_math_mode()  # --portable-math or FV_PORTABLE_MATH=1 takes effect before torch loads (fv_sb3.machine)

from fv_sb3.cli import (
    ShortUsageParser,
    add_dataclass_args,
    apply_tiny,
    dataclass_from_namespace,
    explicit_dests,
    settings_from,
)
from fv_sb3.env.config import ConfigError, add_env_args
from fv_sb3.env.scenario_file import scenario_from_args
from fv_sb3.inputs import option
from fv_sb3.lifecycle import ignore_interrupts
from fv_sb3.marl.method_spec import method_target
from fv_sb3.marl.saved_models import METHODS
from fv_sb3.runtime import configure_process
from fv_sb3.training.checkpoints import CheckpointWarning
from fv_sb3.training.locks import FolderInUse
from fv_sb3.training.ownership import check_new_run
from fv_sb3.training.session import EXECUTION, RESUMING, RUN, TrainConfig, plan_resume, resolve, run_resume, train


@dataclass
class Args(TrainConfig):
    """The command line: :class:`fv_sb3.training.session.TrainConfig`'s options (declared there), then this script's own."""

    hp: list[str] = option([], "override one hyperparameter, repeatable, e.g. --hp n_epochs=10 --hp normalize_value=true",
                           group=RUN)
    resume: bool = option(False, "continue the run in --run-dir exactly from its newest checkpoint, as configured in its "
                          "config.yml (other flags: only --env-steps, --extend, --no-progress-bar, --verbose)", group=RESUMING)
    extend: bool = option(False, "with --resume: train a finished run further, to a larger --env-steps (from its final "
                          "model's state)", group=RESUMING)
    overwrite: bool = option(False, "clear the run files --run-dir holds (another run, finished or not) before training a "
                             "new run there", group=RESUMING)
    no_progress_bar: bool = option(False, "hide the progress bar", group=EXECUTION)
    portable_math: bool = option(False, "the portable math mode: the same bytes on every x86-64 CPU with AVX2, at a cost "
                                 "in speed (docs/results.md#reproducing-on-another-machine); FV_PORTABLE_MATH=1 does the "
                                 "same", group=EXECUTION)


NOT_FLAGS = ("env_overrides", "hyperparams", "final_eval", "device", "progress_bar", "tensorboard")
"""TrainConfig fields without a flag: --set / --env.* give env_overrides, --hp the hyperparameters."""
FLAGS = {"hyperparams_file": "--hyperparams"}
RESUME_FLAGS = {"resume", "run_dir", "env_steps", "extend", "no_progress_bar", "verbose", "portable_math"}
"""What --resume takes (not --overwrite: a resume keeps the run); the run's other options come from its config.yml."""


def build_parser() -> argparse.ArgumentParser:
    """The training options in groups, then the simulator's (each ``--env.OPTION`` listed by ``--help-env``)."""
    parser = ShortUsageParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_args(parser, Args, append=("hp",), exclude=NOT_FLAGS, rename=FLAGS)
    add_env_args(parser, listed=False)
    return parser


def _one_line_warnings(message, category, filename, lineno, file=None, line=None) -> str:  # noqa: ANN001
    return f"warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = apply_tiny(dataclass_from_namespace(Args, ns))
    if (problem := mode_problem(args.portable_math)) is not None:
        parser.error(problem)
    configure_process()  # this process is the suite's own (fv_sb3.runtime)
    warnings.formatwarning = _one_line_warnings  # a skipped checkpoint or a version change: one line each
    warnings.simplefilter("always", CheckpointWarning)
    command = [sys.executable, *sys.argv] if argv is None else ["experiments/train.py", *argv]

    if args.resume:
        if args.run_dir is None:
            parser.error("--resume needs --run-dir DIR (the run folder to continue)")
        given = explicit_dests(parser, argv) - RESUME_FLAGS
        if given:
            flags = ", ".join(sorted(next(a.option_strings[0] for a in parser._actions if a.dest == d) for d in given))
            parser.error(f"--resume continues the run as its {args.run_dir}/config.yml says; {flags} cannot be given "
                         "with it (only --env-steps, --extend, --no-progress-bar, --verbose)")
        changes: dict = {"progress_bar": not args.no_progress_bar}
        if args.env_steps is not None:
            changes["env_steps"] = args.env_steps
        if "verbose" in explicit_dests(parser, argv):
            changes["verbose"] = args.verbose
        try:
            plan = plan_resume(args.run_dir, extend=args.extend, **changes)
        except (ValueError, FileNotFoundError) as exc:
            parser.error(str(exc))
        try:
            result = run_resume(plan, command=command)
        except KeyboardInterrupt:
            return _interrupted(args.run_dir)
        except (FolderInUse, ValueError) as exc:  # another process took the folder, or changed it, meanwhile
            parser.error(str(exc))
        if result.get("result_written"):
            print(f"{args.run_dir} had ended before its result.json was written: written from its final model "
                  f"({result['env_steps']} env steps); the run is finished")
            return 0
        if result.get("resumed") is False:
            print(f"{args.run_dir} is finished: {result['env_steps']} env steps ({result['timesteps']} SB3 timesteps); "
                  "nothing to do (to train it further: --resume --env-steps N --extend)")
            return 0
        return _report(result)
    if args.extend:
        parser.error("--extend goes with --resume (it trains a finished run further)")

    # ---- every option validated before any work starts ----
    if args.method not in METHODS:  # an installed method's name (entry point fv_sb3.methods) stands for its factory
        args.method = method_target(args.method)
    hp_over: dict = {}
    for item in args.hp:
        if "=" not in item:
            parser.error(f"--hp {item!r}: expected KEY=VALUE, e.g. --hp n_epochs=10")
        k, v = item.split("=", 1)
        try:
            hp_over[k.strip()] = yaml.safe_load(v)
        except yaml.YAMLError:
            parser.error(f"--hp {item!r}: the value is not a YAML scalar or list, e.g. --hp actor_net=[64,64]")
    try:
        sc = scenario_from_args(ns)  # a preset or a scenario file, then --env-config, --set, --env.*
        cfg = settings_from(TrainConfig, args, scenario=sc.preset, env_overrides=sc.overrides, hyperparams=hp_over,
                            progress_bar=not args.no_progress_bar)
        cfg, _ = resolve(cfg)
        if not args.overwrite:
            check_new_run(str(cfg.run_dir))
    except (ValueError, ConfigError, FileNotFoundError) as exc:
        parser.error(str(exc))

    # ---- train ----
    try:
        return _report(train(cfg, command=command, overwrite=args.overwrite))
    except KeyboardInterrupt:
        return _interrupted(str(cfg.run_dir))
    except FolderInUse as exc:
        parser.error(str(exc))


def _interrupted(run_dir: str) -> int:
    print(f"interrupted; the run continues from its newest checkpoint with: python experiments/train.py --resume "
          f"--run-dir {run_dir}", file=sys.stderr)
    return 130


def _report(result: dict) -> int:
    print(f"{result['status']}: {result['env_steps']} env steps ({result['timesteps']} SB3 timesteps) "
          f"in {result['wall_s']:.1f} s; run folder {result['run_dir']}")
    if im := result.get("imitation"):
        ho = im.get("held_out") or {}
        print(f"cloned {im['teacher']} before PPO (teacher: {im['episodes']} episodes, {im['teacher_env_steps']} env steps): the actor "
              f"agrees with it on {im['after']['accuracy']:.1f}% of its {im['samples']} decisions; the cloned actor's held-out "
              f"completion {ho.get('completion_rate', float('nan')):.1f}%, battery {ho.get('battery_usage', float('nan')):.1f}% "
              "(imitation.json)")
    fe = result.get("final_eval")
    if fe:
        print(f"held-out evaluation of the final model ({fe['episodes']} episodes from seed {fe['seed']}, sampled actions; "
              "eval.csv's rows evaluate the policy before each rollout's update): "
              f"episode reward {fe['episode_reward_mean']:.1f} +- {fe['episode_reward_std']:.1f}, "
              f"completion {fe['completion_rate']:.1f}%, battery {fe['battery_usage']:.1f}%, "
              f"mean latency {fe['mean_latency']:.2f}")
    return 130 if result["status"] == "interrupted" else 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

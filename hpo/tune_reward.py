"""Tune the reward weights (Table II, eq. 3) and PPO's hyperparameters with Optuna (zoo's ``--optimize``).

    python hpo/tune_reward.py --trials 50                          # TPE + median pruner, SQLite under --out
    python hpo/tune_reward.py --trials 50 --n-jobs 2               # two worker processes, one study
    python hpo/tune_reward.py --multi-objective --trials 50        # completion vs battery usage, Pareto front
    python hpo/tune_reward.py --storage postgresql://user@host/db --study-name s1 --trials 200   # on each machine
    python hpo/tune_reward.py --quick --trials 3                   # smoke test
    python hpo/tune_reward.py --launcher ray --n-jobs 8 --storage postgresql://user@db-host/fv --trials 200   # a Ray cluster
    optuna-dashboard sqlite:///runs/hpo/<study>/study.db           # follow a study live

Each trial samples the reward coefficients and the eq. 3 weight w_L (w_E = 1 - w_L) and PPO's actor and critic
learning rates, epochs, batch size, rollout length, entropy coefficient, GAE lambda, clip range and layer widths
(fv_sb3.tuning.sample_reward_params / sample_ppo_params), trains --seeds-per-trial runs of --env-steps each, and
scores them under the scenario's DEFAULT reward on held-out env seeds TUNING_SEED_BASE + i (never the sampled reward: the objective
must not move with the weights being tuned). Intermediate evaluations (--n-evaluations per run) feed the pruner. A
diverged (NaN) trial is pruned, a failing one recorded as failed; neither stops the study. Ctrl-C marks the running
trial failed and keeps the finished ones; a rerun continues. A trial left running by a killed worker is marked failed
at the next start. --launcher ray starts the --n-jobs worker loops as Ray tasks of one CPU on the cluster at
--ray-address (docs/cluster.md), all on the one study in --storage; each loop sends its trials' run folders back to
--out on this machine. A SQLite file serves one machine only: it is refused when the cluster's nodes have more than
one IP address (use a PostgreSQL URL). --trials is the study's target: trials that finished (complete, pruned, or
failed by an error of their own) count towards it; a trial interrupted by Ctrl-C or lost with its process does not.

--scenario takes a scenario file NAME.yml too, and --env-config / --set change the env of every trial
(docs/extend.md). The default study is <method>_<scenario>_<objective>_v3 in runs/hpo/<study>/ (not under version
control), <scenario> the scenario file's name (or <preset>-<hash> with --set); a study of other env options is
refused. The studies of record in reports/hpo/ are only written with an explicit --out (and their --study-name).
Outputs in --out: best.yaml (for experiments/train.py --hyperparams: PPO in a zoo `default:` block, the reward weights
in `env_overrides:`), trials.csv, history.png, importances.png, pareto.png (multi-objective, with
pareto/trial_<n>.yaml), summary.md, invocations.json (wall-clock of each run) and each trial run's folder with
TensorBoard events under trials/trial_<n>/seed_<k>/tb (tensorboard --logdir <out>/trials).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import optuna

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fv_sb3.machine import apply_math_mode, mode_problem  # noqa: E402

apply_math_mode()  # --portable-math or FV_PORTABLE_MATH=1 takes effect before torch loads (fv_sb3.machine)

from fv_sb3 import tuning  # noqa: E402
from fv_sb3.cli import (  # noqa: E402
    ShortUsageParser,
    add_dataclass_args,
    apply_presets,
    apply_tiny,
    bad_option,
    dataclass_from_namespace,
    module_installed,
    settings_from,
)
from fv_sb3.env import ConfigError  # noqa: E402
from fv_sb3.env.scenario_file import resolve_scenario  # noqa: E402
from fv_sb3.inputs import allowed_words, is_allowed  # noqa: E402
from fv_sb3.lifecycle import ignore_interrupts  # noqa: E402
from fv_sb3.marl.saved_models import METHODS  # noqa: E402
from fv_sb3.tuning import TuneSettings  # noqa: E402
from fv_sb3.tuning.storage import cluster_storage_problem  # noqa: E402


@dataclass
class Args(TuneSettings):
    """The command line: :class:`fv_sb3.tuning.TuneSettings`'s options (defined there), then this script's own."""

    out: str | None = None
    """output folder; default runs/hpo/<study>/ (the studies of record in reports/hpo/ take an explicit --out)"""
    trials: int = 50
    """target number of finished trials of the study (alias --n-trials); a rerun continues up to it"""
    n_jobs: int = 1
    """worker loops (each one torch thread): processes on this machine, or Ray tasks with --launcher ray; they share the study through
    --storage"""
    storage: str | None = None
    """Optuna storage URL; default sqlite:///<out>/study.db, which serves ONE machine only; a postgresql:// URL lets several machines
    share the study (required with --launcher ray on nodes of more than one address)"""
    study_name: str | None = None
    """study name; default <method>_<scenario>_<objective>_v3 (mo for --multi-objective, _quick appended with --quick)"""
    sampler: str = "tpe"
    """tpe | random | cmaes (cmaes needs the cmaes package; not with --multi-objective)"""
    pruner: str | None = None
    """median | halving | none (default: median; none with --multi-objective, which Optuna cannot prune)"""
    n_startup_trials: int = 10
    """trials sampled at random before TPE / CMA-ES model the space, and before the median pruner prunes"""
    tune: str = "both"
    """both | reward | ppo: what the trials sample (the other part stays at its default)"""
    quick: bool = False
    """smoke test: 2048 env steps, 2 evaluations, 3 episodes, 4 env copies (an option given explicitly wins)"""
    timeout: float | None = None
    """stop starting new trials after this many seconds (per worker)"""
    seed: int = 0
    """sampler seed: each trial's draws are seeded from it and the trial number (fv_sb3.tuning.study.trial_seed)"""
    no_tensorboard: bool = False
    """do not write TensorBoard events of the trial runs"""
    launcher: str = "local"
    """where the worker loops run: local (processes of this machine) or ray (Ray tasks of one CPU on the cluster at --ray-address; pip
    install -e '.[ray]'; see docs/cluster.md)"""
    ray_address: str = "auto"
    """the cluster of --launcher ray: auto (Ray's lookup: RAY_ADDRESS, a cluster started on this machine with ray start, else a new one
    on this machine) or the head node's HOST:PORT"""
    portable_math: bool = False
    """the portable math mode: the same bytes on every x86-64 CPU with AVX2, at a cost in speed
    (docs/results.md#reproducing-on-another-machine); FV_PORTABLE_MATH=1 does the same"""
    env_config: str | None = None
    """YAML file of env options of every trial (flat or by section), on top of --scenario's"""
    set: list[str] = field(default_factory=list)
    """override one env option of every trial, repeatable, e.g. --set edge_busy_prob=0.3"""


NOT_FLAGS = ("tune_reward", "tune_ppo", "tensorboard", "env_overrides")
"""TuneSettings fields given by --tune and --no-tensorboard."""
ALIASES = {"trials": ["--n-trials"]}
LAUNCHERS = ("local", "ray")
QUICK = {"env_steps": 2048, "n_evaluations": 2, "eval_episodes": 3, "n_envs": 4}
"""What ``--quick`` sets, for each of these options not given on the command line."""


def build_parser() -> argparse.ArgumentParser:
    parser = ShortUsageParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_args(parser, Args, aliases=ALIASES, exclude=NOT_FLAGS, append=("set",))
    return parser


def parse(argv: Sequence[str] | None = None) -> tuple[argparse.ArgumentParser, Args]:
    """The parser and the parsed options, ``--quick``'s presets applied to the options not given explicitly."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = dataclass_from_namespace(Args, parser.parse_args(argv))
    if args.quick:
        apply_presets(args, parser, argv, QUICK)
    return parser, apply_tiny(args)


def _out_problem(out: Path) -> str | None:
    if out.exists() and not out.is_dir():
        return f"--out {str(out)!r} is a regular file; allowed: a folder (created if missing)"
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"--out {str(out)!r} is under {existing}, a regular file; allowed: a folder (created if missing)"
    return None


def validate(args: Args) -> list[str]:
    """Every option checked before any work starts: the messages name the option, the value and what is allowed.

    The ``--storage`` URL is checked last, and only when every other option is right (its SQLite folder
    is created by the check)."""
    errors = []

    def bad(opt: str, val: object, allowed: str) -> None:
        errors.append(bad_option(opt, val, allowed))

    if args.sampler not in tuning.SAMPLERS:
        bad("sampler", args.sampler, ", ".join(tuning.SAMPLERS))
    if args.pruner is not None and args.pruner not in tuning.PRUNERS:
        bad("pruner", args.pruner, ", ".join(tuning.PRUNERS))
    if args.method not in METHODS:
        bad("method", args.method, ", ".join(METHODS))
    try:
        resolve_scenario(args.scenario, args.env_config, args.set)
    except ConfigError as exc:
        errors.append(str(exc))
    if args.tune not in ("both", "reward", "ppo"):
        bad("tune", args.tune, "both, reward, ppo")
    if args.launcher not in LAUNCHERS:
        bad("launcher", args.launcher, ", ".join(LAUNCHERS))
    elif args.launcher == "ray" and not module_installed("ray"):
        errors.append("--launcher 'ray' needs Ray, which is not installed here; allowed: local, or install it with "
                      "pip install -e '.[ray]'")
    if not args.ray_address.strip():
        bad("ray-address", args.ray_address, "auto or the head node's HOST:PORT, e.g. 10.0.0.1:6379")
    for f in dataclasses.fields(TuneSettings):  # as declared: type, range, choices
        if "check" in f.metadata and not is_allowed(getattr(args, f.name), f.metadata):
            bad(f.name, getattr(args, f.name), allowed_words(f.metadata))
    for k, low in (("trials", 1), ("n_jobs", 1), ("n_startup_trials", 0)):
        if not is_allowed(getattr(args, k), {"check": f"int>={low}"}):
            bad(k, getattr(args, k), f"an integer >= {low}")
    if args.timeout is not None and args.timeout <= 0:
        bad("timeout", args.timeout, "a number of seconds > 0")
    if args.multi_objective:
        if args.pruner not in (None, "none"):
            bad("pruner", args.pruner, "none with --multi-objective (Optuna does not prune multi-objective studies)")
        if args.sampler == "cmaes":
            bad("sampler", args.sampler, "tpe or random with --multi-objective (CMA-ES is single-objective)")
    if args.sampler == "cmaes" and not module_installed("cmaes"):
        errors.append("--sampler=cmaes needs the cmaes package: pip install cmaes")
    if args.out is not None and (problem := _out_problem(Path(args.out))):
        errors.append(problem)
    if not errors and args.storage is not None and (problem := tuning.storage_problem(args.storage)):
        errors.append(problem)
    return errors


def study_and_out(args: Args, name: str | None = None) -> tuple[str, Path]:
    """The study name (default :func:`fv_sb3.tuning.default_study_name`, of the scenario's ``name``) and the output
    folder (default ``runs/hpo/<study>/``, outside version control)."""
    study_name = args.study_name or tuning.default_study_name(args.method, name or args.scenario, args.objective,
                                                              args.multi_objective, args.quick)
    return study_name, Path(args.out) if args.out else ROOT / "runs" / "hpo" / study_name


def main(argv: Sequence[str] | None = None, objective_factory: tuning.ObjectiveFactory = tuning.Objective) -> int:
    """Run the study the command line ``argv`` describes.

    :param objective_factory: builds each worker's objective from the settings (default
        :class:`fv_sb3.tuning.Objective`; picklable for ``--n-jobs`` > 1)
    :return: the exit status: 0 done, 1 a worker process failed before the target, 130 interrupted
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, args = parse(argv)
    errors = validate(args)
    if (problem := mode_problem(args.portable_math)) is not None:
        errors.append(problem)
    if errors:
        parser.error("; ".join(errors))

    # ---- derived values ----
    pruner = args.pruner or ("none" if args.multi_objective else "median")
    sc = resolve_scenario(args.scenario, args.env_config, args.set)  # checked by validate()
    study_name, out = study_and_out(args, sc.name)

    def make_out() -> None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            parser.error(f"--out {str(out)!r} cannot be created ({exc.strerror or exc}); allowed: a folder this user can write")

    if args.storage is None:  # the study's SQLite file goes into --out
        make_out()
    storage = args.storage or tuning.default_storage(out)
    settings = settings_from(TuneSettings, args, out=str(out), scenario=sc.preset, env_overrides=dict(sc.overrides),
                             tune_reward=args.tune != "ppo", tune_ppo=args.tune != "reward", tensorboard=not args.no_tensorboard)
    spec = tuning.StudySpec(storage=storage, study_name=study_name, settings=settings, sampler=args.sampler,
                            pruner=pruner, n_startup_trials=args.n_startup_trials, seed=args.seed,
                            n_trials_total=args.trials, timeout=args.timeout,
                            invocation=f"{socket.gethostname()}:{os.getpid()}:{time.time():.6f}")
    launcher = None
    if args.launcher == "ray":
        from fv_sb3.launch import ray_tasks  # Ray only with --launcher ray

        try:
            ray_tasks.connect(args.ray_address)
        except ray_tasks.RayUnavailable as exc:
            parser.error(str(exc))
        if problem := cluster_storage_problem(storage, ray_tasks.alive_node_ips()):
            parser.error(problem)
        launcher = ray_tasks.StudyWorkers()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:  # reaches the storage, creates the study once (and a new database's schema), checks its directions
        tuning.check_study_env(tuning.create_study(storage, study_name, settings.directions), settings.env_overrides)
    except ValueError as exc:
        parser.error(str(exc))
    make_out()
    tuning.setup_process(torch_threads=1)  # this process is the suite's (and the worker when --n-jobs 1)
    command = " ".join(["hpo/tune_reward.py", *argv])
    print(f"study {study_name!r} in {tuning.shown_url(storage)}: target {args.trials} finished trials, "
          f"{args.n_jobs} worker(s){' as Ray tasks' if launcher else ''}, {args.env_steps} env steps x "
          f"{args.seeds_per_trial} seeds per trial; outputs in {out}", flush=True)
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    res = tuning.run_study(spec, n_jobs=args.n_jobs, objective_factory=objective_factory, launcher=launcher)
    if launcher is not None:
        ray_tasks.shutdown()
        print("ray: worker loops per node: " + ", ".join(f"{ip}: {n}" for ip, n in launcher.per_node.items()), flush=True)

    # ---- outputs (also after Ctrl-C: the study is consistent) ----
    invocations = tuning.record_invocation(out, {"started": started, "command": command, **{
        k: res[k] for k in ("ran", "finished", "wall_s", "interrupted")}})
    study = tuning.create_study(storage, study_name, settings.directions)
    info = {"study_name": study_name, "storage": tuning.shown_url(storage), "sampler": args.sampler, "pruner": pruner,
            "n_startup_trials": args.n_startup_trials, "target_trials": args.trials, "n_jobs": args.n_jobs,
            "invocations": invocations}
    written = tuning.write_outputs(study, out, settings, info)
    print(f"{'interrupted' if res['interrupted'] else 'done'}: {res['ran']} trials now, {res['finished']} finished "
          f"in the study, {res['wall_s']:.0f} s; best trial {written['best']}; states {written['states']}; "
          f"summary {out / 'summary.md'}", flush=True)
    if res["worker_errors"]:
        print(f"worker processes failed: {', '.join(res['worker_errors'])} (see their traceback above); "
              "rerun the same command to continue the study", file=sys.stderr)
    if res["interrupted"]:
        return 130
    return 1 if res["worker_errors"] and res["finished"] < args.trials else 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

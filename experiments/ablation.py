"""The ablation of Table III: every method over seeds, held-out evaluation, honest statistics, a check against the record.

    python experiments/ablation.py                                # the default study (`make run`), into runs/ablation/
    python experiments/ablation.py --jobs 2 --methods default,variants
    python experiments/ablation.py --scenario paper_network_aware
    python experiments/ablation.py --quick                        # smoke test, into runs/ablation-quick/
    python experiments/ablation.py --policy my_policies:EdgeFirst # a policy of your own as a row of Table III
    PYTHONPATH=. python experiments/ablation.py --scenario examples/busy_edge.yml --methods default,examples.methods:a2c
                                                                  # a scenario and a learned method of your own (docs/extend.md)
    python experiments/ablation.py --report-only --out reports    # rebuild the record's tables and figures, no training
    python experiments/ablation.py --out reports                  # (re)write the committed record itself
    python experiments/ablation.py --launcher ray --ray-address 10.0.0.1:6379   # on a Ray cluster (docs/cluster.md)
    python experiments/ablation.py --fleet-sizes 4,8,16,32 --methods mappo,ippo,heuristics --out runs/fleet

Grid: every (method, scenario, seed) is an independent job with its own folder under
``<out>/<scenario>/runs/<method>_s<seed>/`` (``train/`` holds the train run, ``result.json`` the
held-out KPIs, the per-episode values, the job's settings and the code version); heuristics and
``--policy`` rows are jobs ``runs/<name>/``, the generalization evaluations jobs
``generalization/<method>_s<seed>__<preset>/``. Results are written as each job finishes; a rerun
skips the finished jobs whose settings match and resumes interrupted ones from their checkpoints;
Ctrl-C keeps everything finished (and the running trainings' checkpoints) and exits with status 130.
A folder holding results of other settings (budget, episodes, hyperparameters, ...) stops the run
before any work, naming the folders and the settings with both values: use another ``--out``, or
``--overwrite`` to redo those jobs. The reports are built from the jobs of the grid asked for only.

Fleet-size study: ``--fleet-sizes 4,8,16,32`` makes each N its own study under ``<out>/n<N>/<scenario>/``
(the same layout, resume and ``--report-only`` per N), every job trained and evaluated with the env option
``n_drones=N`` (and ``--server-scaling``, if given), both recorded in each job's settings, so a folder of
another N or capacity is never reused. Fleet studies have no generalization cells and no record check;
``experiments/fleet_size.py`` builds the study's report across N from the saved results.

Record check: at the end, each scenario's Table III is compared cell by cell with the record in
``--compare-to`` (default ``reports/``): "identical", or the cells that differ with both values and
the difference, and for the learned methods whether the new IQM of reward and completion lies inside
the record's 95% stratified-bootstrap CI of the IQM (``stats.csv``).

Protocol: learned methods train for the paper's budget (200k env steps, the YAMLs), then their final
model is evaluated under the learned rows' protocol (held-out env seeds ``EVAL_SEED_BASE + i``, sampled actions), heuristics
under theirs (env seeds ``HEURISTIC_SEED_BASE + i``), as ``fv_sb3.evaluation.protocol.PROTOCOLS`` declares them. Reports
(:mod:`fv_sb3.analysis.reports`): ``table3.md/.csv``, ``stats.md/.csv``
(IQM, stratified bootstrap CIs, probability of improvement), ``generalization.md/.csv``,
``fig4_learning_curves.png``, ``fig3_network.png``, and ``ablation_log.jsonl`` (one line per run of
this script: command, grid, wall-clock).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
from pathlib import Path

from fv_sb3.machine import apply_math_mode, math_mode, mode_problem

apply_math_mode()  # --portable-math or FV_PORTABLE_MATH=1 takes effect before torch loads (fv_sb3.machine)

from fv_sb3.cli import explicit_dests  # noqa: E402
from fv_sb3.commands.ablation import (  # noqa: E402
    Args,
    Grid,
    OptionError,
    Study,
    build_parser,
    check_record,
    parse_args,
    run_study,
    select_jobs,
    validate,
    write_scenario,
)
from fv_sb3.lifecycle import ignore_interrupts  # noqa: E402
from fv_sb3.runtime import configure_process  # noqa: E402
from fv_sb3.study.grid import GridPlan, plan_grid  # noqa: E402
from fv_sb3.study.jobs import AblationSettings, Job  # noqa: E402
from fv_sb3.training.locks import FolderInUse, folder_lock  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(argv)
    given = explicit_dests(parser, argv)
    if (problem := mode_problem(args.portable_math)) is not None:
        parser.error(problem)
    args.portable_math = math_mode() == "portable"
    configure_process()  # this process is the suite's own (fv_sb3.runtime); its workers set it too
    planned: list[tuple[Args, AblationSettings, list[Job], GridPlan, str]] = []
    owner = contextlib.ExitStack()  # the grid folder's lock, held until the grid ends (fv_sb3.training.locks)
    try:
        grid = validate(args, given)
        if not args.report_only:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            owner.enter_context(folder_lock(args.out, "grid folder"))
        for study in grid.studies:  # every study planned and checked before any work
            st_args = dataclasses.replace(args, out=study.out, scenario=study.scenarios)
            if study.label or study.scenario is not None:
                st_args.compare_to = "none"  # the record is of the presets' own env and fleet
            settings = dataclasses.replace(grid.settings, env_overrides=dict(study.env_overrides))
            jobs = select_jobs(st_args, grid, given, study)
            plan = plan_grid(jobs, settings, overwrite=args.overwrite and not args.report_only)
            check_record(st_args, plan)
            planned.append((st_args, settings, jobs, plan, _heading(study)))
    except (OptionError, FolderInUse) as exc:
        parser.error(str(exc))
    with owner:
        return _run_studies(args, argv, parser, grid, planned)


def _heading(study: Study) -> str:
    """The line a study of several starts with: its scenario of your own and fleet size ("" for a plain study)."""
    sc = study.scenario
    own = (f"scenario {sc.name} ({sc.preset} with " + ", ".join(f"{k}={v}" for k, v in sc.overrides.items()) + ")"
           if sc is not None else "")
    return ", ".join(x for x in (own, f"fleet size {study.label}" if study.label else "") if x)


def _run_studies(args: Args, argv: list[str] | None, parser: argparse.ArgumentParser, grid: Grid,
                 planned: list[tuple[Args, AblationSettings, list[Job], GridPlan, str]]) -> int:
    """Run the planned studies one after the other; the exit status."""
    launcher, where = None, ""
    if args.launcher == "ray" and not args.report_only:
        from fv_sb3.launch import ray_tasks  # Ray only with --launcher ray

        try:
            cluster = ray_tasks.connect(args.ray_address)
        except ray_tasks.RayUnavailable as exc:
            parser.error(str(exc))
        launcher = ray_tasks.RayExecutor
        where = f"Ray tasks on {cluster['nodes']} node(s), {cluster['cpus']} CPUs"
    status = 0
    try:
        for st_args, settings, jobs, plan, heading in planned:
            if heading:
                print(f"== {heading}: {st_args.out}/", flush=True)
            study = next(s for s in grid.studies if s.out == st_args.out)
            if study.scenario is not None and not args.report_only:
                write_scenario(study)
            st = run_study(st_args, argv, grid, settings, jobs, plan, launcher, where)
            status = max(status, st)
            if st == 130:
                break
    finally:
        if launcher is not None:
            ray_tasks.shutdown()
    if any(s.label for s in grid.studies) and status != 130:
        print(f"fleet-size report across N: python experiments/fleet_size.py --from {args.out} --out <folder>")
    return status


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

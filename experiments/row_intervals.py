"""Means with 95% stratified-bootstrap intervals of a study's learned rows beside the record's rows (a Markdown table).

    python experiments/row_intervals.py --from runs/bc_study --record reports --cloned \\
        --methods mmde,mmde_bw,mmde_urgent,round_robin,planner

Reads ``<from>/<scenario>/runs/*/result.json`` and ``<record>/<scenario>/runs/*/result.json`` (nothing is trained
or evaluated) and prints, for each KPI, the mean and its 95% stratified-bootstrap interval of: the record's
base rows (each study row's training method, or ``--base``) on all their seeds and on ``--seeds``; with
``--cloned`` the study rows' actors after behaviour cloning (``train/imitation.json``); the study's learned rows
(``--rows``); the record's heuristic and planning rows (``--methods``; default the MMDE family and the planning
rows), :mod:`fv_sb3.analysis.intervals`. The same results give the same table.
"""

from __future__ import annotations

import argparse
import sys

from fv_sb3.analysis.intervals import IntervalError, interval_rows, intervals_table
from fv_sb3.cli import ShortUsageParser, add_bootstrap_reps, apply_tiny, bootstrap_reps_problem, output_file_problem
from fv_sb3.commands.ablation import OptionError, parse_seeds
from fv_sb3.env.presets import scenario_problem
from fv_sb3.io import atomic_write_text
from fv_sb3.lifecycle import ignore_interrupts


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(prog="row_intervals.py", description=__doc__.split("\n\n")[0],
                         formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--from", dest="src", required=True, help="the study: the --out folder of experiments/ablation.py")
    p.add_argument("--record", default="reports", help="the --out folder of the rows compared with (default: reports)")
    p.add_argument("--scenario", default="paper_network_aware", help="the studies' scenario (default: paper_network_aware)")
    p.add_argument("--rows", default=None, help="comma list of the study's learned rows (default: all)")
    p.add_argument("--base", default=None,
                   help="comma list of the record's learned rows (default: the training method of each study row)")
    p.add_argument("--seeds", default=None, help="training seeds of the record's restricted rows, e.g. 0-2 "
                   "(default: the study rows' seeds)")
    p.add_argument("--methods", default=None, help="comma list of the record's heuristic and planning rows, or none "
                   "(default: mmde, mmde_bw, mmde_urgent and the planning rows recorded)")
    p.add_argument("--cloned", action="store_true", help="add the cloned actors before PPO (train/imitation.json)")
    add_bootstrap_reps(p)
    p.add_argument("--out", default=None, help="also write the table to this file")
    return p


def _names(spec: str | None) -> list[str] | None:
    return None if spec is None else [] if spec.strip() == "none" else [m.strip() for m in spec.split(",") if m.strip()]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = apply_tiny(parser.parse_args(argv))
    problem = scenario_problem(a.scenario)
    if problem:
        parser.error(problem)
    problem = bootstrap_reps_problem(a.bootstrap_reps)
    if problem:
        parser.error(problem)
    problem = output_file_problem(a.out) if a.out else None
    if problem:
        parser.error(f"--out {a.out!r} {problem}; allowed: a file this user can write")
    try:
        seeds = None if a.seeds is None else parse_seeds(a.seeds)
        rows = interval_rows(a.src, a.record, a.scenario, rows=_names(a.rows), base=_names(a.base), seeds=seeds,
                             methods=_names(a.methods), cloned=a.cloned, reps=a.bootstrap_reps)
    except (IntervalError, OptionError) as exc:
        parser.error(str(exc))
    table = intervals_table(rows)
    print(table, end="")
    if a.out:
        atomic_write_text(a.out, table)
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

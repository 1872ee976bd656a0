"""The completion-vs-battery trade-off of a study (which learned rows dominate which heuristic) from its saved results.

    python experiments/ablation.py --scenario paper_network_aware --out reports
    python experiments/tradeoff.py --from reports --scenario paper_network_aware

Reads ``<from>/<scenario>/runs/*/result.json`` (nothing is trained or evaluated) and writes
``tradeoff.csv``, ``tradeoff.md`` and ``tradeoff.png`` into ``--out`` (default: the study's own folder,
``<from>/<scenario>/``), :mod:`fv_sb3.analysis.tradeoff`; the same results give the same files byte for byte.
"""

from __future__ import annotations

import argparse
import sys

from fv_sb3.analysis.tradeoff import TradeoffError, build_tradeoff_report
from fv_sb3.cli import ShortUsageParser, add_bootstrap_reps, apply_tiny, bootstrap_reps_problem, output_dir_problem
from fv_sb3.env.presets import scenario_problem
from fv_sb3.lifecycle import ignore_interrupts
from fv_sb3.study.jobs import study_dir


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(prog="tradeoff.py", description=__doc__.split("\n\n")[0],
                         formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--from", dest="src", default="reports", help="the ablation's --out folder (default: reports)")
    p.add_argument("--scenario", default="paper_network_aware", help="the study's scenario (default: paper_network_aware)")
    p.add_argument("--out", default=None, help="folder the report is written to (default: <from>/<scenario>/)")
    add_bootstrap_reps(p)
    p.add_argument("--no-figure", action="store_true", help="write the tables only, not tradeoff.png")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = apply_tiny(parser.parse_args(argv))
    problem = scenario_problem(a.scenario)
    if problem:
        parser.error(problem)
    problem = bootstrap_reps_problem(a.bootstrap_reps)
    if problem:
        parser.error(problem)
    root = study_dir(a.src, a.scenario)
    if not root.is_dir():
        parser.error(f"--from {a.src!r} holds no study of {a.scenario} ({root} is not a folder); "
                     "allowed: the --out of experiments/ablation.py")
    out = a.out or str(root)
    problem = output_dir_problem(out)
    if problem:
        parser.error(f"--out {out!r} {problem}; allowed: a folder this user can write in (it is created)")
    try:
        written = build_tradeoff_report(a.src, out, a.scenario, reps=a.bootstrap_reps, figure=not a.no_figure)
    except TradeoffError as exc:
        parser.error(str(exc))
    print("trade-off: wrote " + ", ".join(str(p) for p in written.values()))
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

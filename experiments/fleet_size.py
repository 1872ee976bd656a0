"""The fleet-size study's report (KPIs against N) from the saved results of ``ablation.py --fleet-sizes``.

    python experiments/ablation.py --fleet-sizes 4,8,16,32 --methods mappo,ippo,heuristics --env-steps 100000 --out runs/fleet
    python experiments/fleet_size.py --from runs/fleet --out reports/fleet_size

Reads ``<from>/n<N>/<scenario>/runs/*/result.json`` for every N found (nothing is trained or evaluated)
and writes ``fleet_size.csv``, ``fleet_size.md`` and ``fleet_size.png`` into ``--out``
(:mod:`fv_sb3.analysis.fleet_size`); the same results give the same files byte for byte.
"""

from __future__ import annotations

import argparse
import sys

from fv_sb3.analysis.fleet_size import FleetReportError, build_fleet_report, fleet_studies
from fv_sb3.cli import ShortUsageParser, add_bootstrap_reps, apply_tiny, bad_option, bootstrap_reps_problem, output_dir_problem
from fv_sb3.env import list_presets
from fv_sb3.lifecycle import ignore_interrupts


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(prog="fleet_size.py", description=__doc__.split("\n\n")[0],
                         formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--from", dest="src", default="runs/fleet",
                   help="the fleet-size study's --out folder, holding n<N>/<scenario>/ (default: runs/fleet)")
    p.add_argument("--out", default="reports/fleet_size", help="folder the report is written to (default: reports/fleet_size)")
    p.add_argument("--scenario", default="network_aware", help="the studies' scenario (default: network_aware)")
    add_bootstrap_reps(p)
    p.add_argument("--no-figure", action="store_true", help="write the tables only, not fleet_size.png")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = apply_tiny(parser.parse_args(argv))
    presets = list_presets()
    if a.scenario not in presets:
        parser.error(bad_option("scenario", a.scenario, ", ".join(presets)))
    problem = bootstrap_reps_problem(a.bootstrap_reps)
    if problem:
        parser.error(problem)
    if not fleet_studies(a.src, a.scenario):
        parser.error(f"--from {a.src!r} holds no fleet-size study of {a.scenario} (n<N>/{a.scenario}/runs/*/result.json); "
                     "allowed: the --out of experiments/ablation.py --fleet-sizes")
    problem = output_dir_problem(a.out)
    if problem:
        parser.error(f"--out {a.out!r} {problem}; allowed: a folder this user can write in (it is created)")
    try:
        written = build_fleet_report(a.src, a.out, a.scenario, reps=a.bootstrap_reps, figure=not a.no_figure)
    except FleetReportError as exc:
        parser.error(str(exc))
    print("fleet size: wrote " + ", ".join(str(p) for p in written.values()))
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

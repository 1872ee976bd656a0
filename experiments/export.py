"""Export the decentralized actor of a trained model to ONNX: the file one drone runs onboard.

    python experiments/export.py runs/mappo_s0/final_model.zip --out actor.onnx
    python experiments/export.py --runs reports/network_aware --out reports/network_aware/actors
    python experiments/evaluate.py --policy actor.onnx --deterministic      # evaluate from the file

The first form exports one model (mappo, ippo, mappo_masked or mappo_lstm); the second every
``DIR/**/train/final_model.zip`` (the ablation's ``<scenario>/runs/<method>_s<seed>/train/``) as
``OUT/<method>_s<seed>.onnx``, skipping CPPO, whose actor reads the global state. Files are written
atomically. The graph, its inputs and outputs and its metadata are described in ``fv_sb3.deploy.onnx_export``
and docs/deploy.md.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from fv_sb3.cli import (
    ShortUsageParser,
    add_dataclass_args,
    dataclass_from_namespace,
    output_dir_problem,
    output_file_problem,
    usage_error,
)
from fv_sb3.deploy.onnx_export import (
    EXPORTABLE_METHODS,
    ExportError,
    export_actor,
    export_runs,
    find_run_models,
    saved_method,
)
from fv_sb3.lifecycle import ignore_interrupts

PROG = "export.py"


@dataclass
class Args:
    out: str | None = None
    """the actor file to write (PATH.onnx); with --runs, the folder of the actor files"""
    runs: str | None = None
    """export every DIR/**/train/final_model.zip (an ablation's scenario folder) instead of one model"""


def build_parser() -> argparse.ArgumentParser:
    parser = ShortUsageParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", nargs="?", default=None, help="a saved model RUN_DIR/final_model.zip")
    add_dataclass_args(parser, Args)
    return parser


def _check_onnx() -> str | None:
    try:
        import onnx  # noqa: F401
    except ImportError:
        return "exporting needs the onnx package: pip install 'fv_sb3[onnx]'"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = dataclass_from_namespace(Args, ns)
    model = ns.model
    # ---- every input checked before any work starts ----
    if (model is None) == (args.runs is None):
        return usage_error(PROG, "give one model (RUN_DIR/final_model.zip) or --runs DIR, not both and not neither")
    if args.out is None:
        return usage_error(PROG, "--out is required: the actor file PATH.onnx (with --runs: the folder of the actor files)")
    out = Path(args.out)
    if model is not None:
        if out.suffix != ".onnx":
            return usage_error(PROG, f"--out {args.out!r}: an actor file name must end in .onnx")
        if out.is_dir():
            return usage_error(PROG, f"--out {args.out!r} is a folder; give the actor file PATH.onnx")
        problem = output_file_problem(out)
        if problem:
            return usage_error(PROG, f"--out {args.out!r} {problem}; allowed: a file path in a folder this user can write in")
        try:
            method = saved_method(model)
        except (FileNotFoundError, ExportError) as exc:
            return usage_error(PROG, str(exc))
        if method not in EXPORTABLE_METHODS:
            return usage_error(PROG, f"{model} is a {method} model: its actor reads the global state (every drone's features), "
                         f"so it cannot run on one drone; export one of {', '.join(EXPORTABLE_METHODS)}")
    else:
        if not Path(args.runs).is_dir():
            return usage_error(PROG, f"--runs {args.runs!r}: no such folder (give an ablation scenario folder, e.g. reports/network_aware)")
        if out.exists() and not out.is_dir():
            return usage_error(PROG, f"--out {args.out!r} is a file; with --runs it is the folder of the actor files")
        problem = output_dir_problem(out)
        if problem:
            return usage_error(PROG, f"--out {args.out!r} {problem}; allowed: a folder this user can write in (it is created)")
        try:
            found = find_run_models(args.runs)
            for path in found.values():
                saved_method(path)
        except (FileNotFoundError, ExportError) as exc:
            return usage_error(PROG, str(exc))
        if not found:
            return usage_error(PROG, f"--runs {args.runs!r}: no */train/final_model.zip under it (an ablation writes "
                         "<scenario>/runs/<method>_s<seed>/train/final_model.zip)")
    missing = _check_onnx()
    if missing:
        return usage_error(PROG, missing)

    # ---- export ----
    try:
        if model is not None:
            path = export_actor(model, out)
            print(f"wrote {path} ({method}, {path.stat().st_size} bytes)")
            return 0
        written = export_runs(args.runs, out)
    except ExportError as exc:  # a file that passed the checks above but does not load
        return usage_error(PROG, str(exc))
    except OSError as exc:  # the output folder changed since it was checked
        return usage_error(PROG, f"--out {args.out!r} cannot be written ({exc.strerror or exc})")
    print(f"{len(written)} actor files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored

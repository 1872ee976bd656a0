"""Write the table of ``TrainConfig``'s options in ``docs/training.md`` from their declarations.

    python scripts/options_table.py            # rewrite the table
    python scripts/options_table.py --check    # exit 1 if the table is not what this script writes

The table sits between the lines ``<!-- options: TrainConfig -->`` and ``<!-- /options -->``; each row is
one field declared with :func:`fv_sb3.inputs.option` (:func:`fv_sb3.cli.options_table`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
PAGE = ROOT / "docs" / "training.md"
START, END = "<!-- options: TrainConfig -->\n", "<!-- /options -->\n"


def page() -> str:
    """``docs/training.md`` with its options table as the declarations write it."""
    from fv_sb3.cli import options_table
    from fv_sb3.training.session import TrainConfig

    train = ROOT / "experiments" / "train.py"
    text = PAGE.read_text(encoding="utf-8")
    before, rest = text.split(START, 1)
    _, after = rest.split(END, 1)
    none = {"env_overrides": "--set, --env.*, --env-config", "hyperparams": "--hp", "hyperparams_file": "--hyperparams",
            "final_eval": "", "device": "", "progress_bar": "--no-progress-bar", "tensorboard": ""}
    assert train.is_file()
    return before + START + options_table(TrainConfig, none) + END + after


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if the table is stale, writing nothing")
    args = parser.parse_args(argv)
    new = page()
    if args.check:
        return 0 if new == PAGE.read_text(encoding="utf-8") else 1
    PAGE.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

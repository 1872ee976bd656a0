"""Write ``fv_sb3/data/example_trace.csv``, the trace the ``network_trace`` preset replays.

The file is synthetic, not a recording: 400 steps x 4 drones of the ``markov`` network model with
the ``network_markov`` preset's options (a Gilbert-Elliott channel per drone), drawn in one block
from ``numpy.random.default_rng(SEED)`` and rounded to 4 decimals. Rerun to rebuild it byte for byte::

    python fv_sb3/data/make_example_trace.py [OUT.csv]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fv_sb3.env.network.markov import MarkovNetwork
from fv_sb3.env.network.tracefile import write_trace
from fv_sb3.env.presets import make_config

SEED = 2024
STEPS, DRONES = 400, 4
OUT = Path(__file__).resolve().parent / "example_trace.csv"
COMMENT = (
    f"Synthetic link trace, not a recording: {STEPS} steps x {DRONES} drones drawn from fv_sb3's markov network\n"
    f"model (network_markov preset options) with numpy.random.default_rng({SEED}), by\n"
    "fv_sb3/data/make_example_trace.py (rerun it to rebuild this file). One row per step and drone;\n"
    "bandwidth in Mbit/s, latency in ms, loss rate in [0, 1]."
)


def example_trace_text(path: str | Path = OUT) -> str:
    """Draw the example trace and write it to ``path``; return the file's text."""
    cfg = make_config("network_markov", n_drones=DRONES)
    tr = MarkovNetwork(cfg).sample(np.random.default_rng(SEED), DRONES, 0, STEPS)
    return write_trace(path, tr.bandwidth, tr.latency, tr.loss, comment=COMMENT)


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    example_trace_text(out)
    print(f"wrote {out}")

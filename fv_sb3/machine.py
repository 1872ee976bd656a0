"""The machine a result is made on, and the math mode that decides whether its floats travel to other CPUs.

The same seed gives the same bytes on the same kind of machine. Across CPUs, the float results of
training depend on the code path the math libraries pick for the CPU at hand: MKL (every matrix
product, and the QR of orthogonal initialisation) and ATen's vectorized kernels (activations,
reductions) choose among SSE, AVX2 and AVX-512 code that rounds differently. Two math modes:

- ``fast`` (default): every library takes the CPU's best path. Bit-identical on machines of the same
  kind; across kinds, learned rows agree within their confidence intervals (statistically), not bit
  for bit.
- ``portable`` (``--portable-math`` on the suite's scripts, or ``FV_PORTABLE_MATH=1``): the libraries
  are pinned to code paths every x86-64 CPU with AVX2 runs alike, :data:`PORTABLE_ENV`: MKL's
  conditional numerical reproducibility in its ``COMPATIBLE`` mode (the one setting that moves the
  numbers between CPU vendors), ATen's kernels capped at AVX2 (an AVX-512 machine gives the AVX2
  machine's bytes; without AVX they would differ again) and oneDNN capped at AVX2. These are read
  once, when torch loads, so the mode is set
  in the environment before the first ``import torch`` of a process (:func:`apply_math_mode`, called
  by each script before its imports) and reaches the suite's worker processes through the
  environment (the process pools) or Ray's ``runtime_env`` (:func:`worker_env`).

:func:`machine_info` describes the CPU and the math libraries' state for ``versions.json`` and
``result.json``. This module does not import torch: importing it leaves the math mode open.
"""

from __future__ import annotations

import functools
import os
import platform
import re
import sys
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = [
    "FLAG",
    "MODES",
    "PORTABLE_ENV",
    "SWITCH",
    "MathModeError",
    "apply_math_mode",
    "cpu_info",
    "cpu_label",
    "machine_info",
    "math_mode",
    "mode_problem",
    "portable_requested",
    "worker_env",
]

FLAG = "--portable-math"
"""The command-line switch of the portable mode (the suite's scripts read it before their imports)."""
SWITCH = "FV_PORTABLE_MATH"
"""The environment variable of the portable mode: ``1`` on, anything else (or unset) off."""
MODES = ("fast", "portable")
PORTABLE_ENV: dict[str, str] = {
    "MKL_CBWR": "COMPATIBLE",
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
"""What the portable mode sets before torch loads: each library's CPU-independent code path."""


class MathModeError(RuntimeError):
    """The portable mode was asked for in a process whose torch is already loaded with other settings."""


def portable_requested(argv: Sequence[str] | None = None, environ: Mapping[str, str] | None = None) -> bool:
    """Whether the command line (``--portable-math``) or the environment (``FV_PORTABLE_MATH=1``) asks for it."""
    environ = os.environ if environ is None else environ
    argv = sys.argv[1:] if argv is None else argv
    return FLAG in argv or environ.get(SWITCH) == "1"


def _settings_in_effect(environ: Mapping[str, str]) -> bool:
    return all(environ.get(k) == v for k, v in PORTABLE_ENV.items())


def apply_math_mode(argv: Sequence[str] | None = None) -> str:
    """Set this process's math mode from ``argv`` / the environment, before torch loads; the mode.

    Portable: :data:`PORTABLE_ENV` and ``FV_PORTABLE_MATH=1`` are written into ``os.environ`` (which
    the process's children inherit).

    :raises MathModeError: portable asked for after torch was loaded without its settings
    """
    if not portable_requested(argv):
        return "fast"
    if "torch" in sys.modules and not _settings_in_effect(os.environ):
        raise MathModeError(f"{FLAG} must take effect before torch loads: set {SWITCH}=1 in the environment "
                            "of the process, or call fv_sb3.machine.apply_math_mode() before importing torch")
    os.environ.update(PORTABLE_ENV)
    os.environ[SWITCH] = "1"
    return "portable"


def mode_problem(portable: bool) -> str | None:
    """Why this process cannot run in the mode asked (``portable``, or ``FV_PORTABLE_MATH=1``); None when it can."""
    if (portable or os.environ.get(SWITCH) == "1") and math_mode() != "portable":
        return (f"{FLAG}: the portable math mode must take effect before torch loads, and this process loaded torch "
                f"in the fast one; give {FLAG} on the command line of the suite's scripts or set {SWITCH}=1 in the "
                "environment before starting Python")
    return None


def math_mode(environ: Mapping[str, str] | None = None) -> str:
    """This process's math mode: ``portable`` when its settings are in the environment, else ``fast``."""
    environ = os.environ if environ is None else environ
    return "portable" if environ.get(SWITCH) == "1" and _settings_in_effect(environ) else "fast"


def worker_env() -> dict[str, str]:
    """The environment variables a worker on another node needs to run in this process's math mode."""
    return {**PORTABLE_ENV, SWITCH: "1"} if math_mode() == "portable" else {}


def cpu_info(cpuinfo: str | None = None) -> dict[str, Any]:
    """The CPU: vendor, model name, family, model and its widest vector extension (Linux ``/proc/cpuinfo``;
    elsewhere ``platform``'s processor string)."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
                cpuinfo = f.read()
        except OSError:
            cpuinfo = ""
    first = cpuinfo.split("\n\n", 1)[0]
    fields = dict(re.findall(r"^([^\t:\n]+?)\s*:\s*(.*)$", first, flags=re.MULTILINE))
    flags = set(fields.get("flags", "").split())
    widest = next((isa for isa, flag in (("AVX-512", "avx512f"), ("AVX2", "avx2"), ("AVX", "avx"), ("SSE4.2", "sse4_2"))
                   if flag in flags), None)
    return {
        "vendor": fields.get("vendor_id") or platform.machine(),
        "model_name": fields.get("model name") or platform.processor() or "unknown",
        "family": fields.get("cpu family"),
        "model": fields.get("model"),
        "vector_isa": widest,
        "cores": os.cpu_count(),
    }


def cpu_label(cpu: dict[str, Any] | None = None) -> str:
    """``model name (vendor family F model M)`` of :func:`cpu_info` (this machine's, by default): the CPU a benchmark names."""
    cpu = cpu or cpu_info()
    return f"{cpu['model_name']} ({cpu['vendor']} family {cpu['family']} model {cpu['model']})"


def _mkl_version(config: str) -> str | None:
    found = re.search(r"Math Kernel Library Version ([^\s]+)", config)
    return found.group(1) if found else None


@functools.cache
def _fixed_facts() -> dict[str, Any]:
    """What cannot change in a process once torch is loaded: the CPU, the ISA torch dispatches to, MKL's version."""
    import torch as th

    return {
        "cpu": cpu_info(),
        "torch_cpu_capability": th.backends.cpu.get_cpu_capability(),
        "mkl": _mkl_version(th.__config__.show()) if th.backends.mkl.is_available() else None,
    }


def machine_info() -> dict[str, Any]:
    """The CPU, the math libraries and their state in this process: the ISA torch dispatches to, MKL's
    version and CBWR mode, oneDNN's ISA cap, the thread counts and the math mode.

    Loads torch (call it where the result is made, not before :func:`apply_math_mode`)."""
    import torch as th

    fixed = _fixed_facts()
    return {
        "cpu": dict(fixed["cpu"]),
        "math_mode": math_mode(),
        "torch_cpu_capability": fixed["torch_cpu_capability"],
        "mkl": fixed["mkl"],
        "mkl_cbwr": os.environ.get("MKL_CBWR", "auto"),
        "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", "all"),
        "torch_threads": th.get_num_threads(),
        "torch_interop_threads": th.get_num_interop_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "mkl_num_threads": os.environ.get("MKL_NUM_THREADS"),
    }

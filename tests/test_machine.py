"""The machine a result is made on, and the portable math mode: the same bytes of a training run on every
x86-64 CPU with AVX2, the mode recorded, passed to workers, and kept by a resumed run."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from fv_sb3 import machine
from fv_sb3.training.run_folder import versions

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "experiments" / "train.py"

PORTABLE_EVAL_CSV_SHA256 = "f5092b8b7f131b13319a1b8752e41a4c300f8f3107f694233a1b92c5de97a684"
"""sha256 of the eval.csv of ``train.py --method mappo --seed 0 --env-steps 20000 --eval-freq 20000`` in the
portable math mode (its one row: completion 65.20833333333333 at 20 000 env steps)."""

CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu sse sse2 sse4_2 avx avx2 avx512f

processor\t: 1
vendor_id\t: GenuineIntel
"""


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in (machine.SWITCH, *machine.PORTABLE_ENV)}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def _has_avx2() -> bool:
    return platform.machine() in ("x86_64", "AMD64") and machine.cpu_info()["vector_isa"] in ("AVX2", "AVX-512")


def test_cpu_info_reads_vendor_model_and_the_widest_vector_extension():
    info = machine.cpu_info(CPUINFO)
    assert info["vendor"] == "GenuineIntel" and info["family"] == "6" and info["model"] == "143"
    assert info["model_name"] == "Intel(R) Xeon(R) Platinum 8480+" and info["vector_isa"] == "AVX-512"


def test_versions_name_the_cpu_the_math_libraries_threads_and_the_mode():
    info = versions()["machine"]
    assert set(info["cpu"]) >= {"vendor", "model_name", "family", "model"}
    assert info["math_mode"] == "fast" and info["mkl_cbwr"] == os.environ.get("MKL_CBWR", "auto")
    assert info["torch_cpu_capability"] and isinstance(info["torch_threads"], int)


@pytest.mark.parametrize(("argv", "environ", "asked"), [
    ([], {}, False), (["--portable-math"], {}, True), ([], {machine.SWITCH: "1"}, True), ([], {machine.SWITCH: "0"}, False),
])
def test_the_portable_mode_is_asked_for_by_the_flag_or_the_environment(argv, environ, asked):
    assert machine.portable_requested(argv, environ) is asked


def test_the_portable_mode_is_refused_once_torch_is_loaded_in_the_fast_one(monkeypatch):
    import torch  # noqa: F401 - loaded, as in any test process

    for k in (machine.SWITCH, *machine.PORTABLE_ENV):
        monkeypatch.delenv(k, raising=False)
    assert machine.apply_math_mode([]) == "fast"
    with pytest.raises(machine.MathModeError, match="before torch loads"):
        machine.apply_math_mode(["--portable-math"])
    assert machine.mode_problem(True) is not None and machine.mode_problem(False) is None


def test_importing_the_module_leaves_torch_unloaded():
    code = "import sys, fv_sb3.machine; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(), check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_a_script_sets_the_portable_mode_before_torch_loads_and_its_children_inherit_it(how):
    code = ("import sys; sys.argv = ['x'] + sys.argv[1:]; from fv_sb3.machine import apply_math_mode, math_mode; "
            "apply_math_mode(); import torch, os, subprocess; "
            "child = subprocess.run([sys.executable, '-c', 'import torch; print(torch.backends.cpu.get_cpu_capability())'], "
            "capture_output=True, text=True).stdout.strip(); "
            "print(math_mode(), torch.backends.cpu.get_cpu_capability(), os.environ['MKL_CBWR'], child)")
    args, env = (["--portable-math"], _env()) if how == "flag" else ([], _env(**{machine.SWITCH: "1"}))
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, check=True)
    mode, capability, cbwr, child = out.stdout.split()
    assert (mode, cbwr) == ("portable", "COMPATIBLE")
    if _has_avx2():
        assert capability == child == "AVX2"


@pytest.fixture(scope="module")
def portable_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("portable") / "mappo_s0"
    p = subprocess.run([sys.executable, str(TRAIN), "--method", "mappo", "--seed", "0", "--env-steps", "20000",
                        "--eval-freq", "20000", "--run-dir", str(run), "--no-progress-bar", "--portable-math"],
                       capture_output=True, text=True, env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    return run


@pytest.mark.skipif(not _has_avx2(), reason="the portable mode's bytes are pinned for x86-64 CPUs with AVX2")
def test_portable_math_gives_the_pinned_bytes_of_a_20000_step_run(portable_run):
    data = (portable_run / "eval.csv").read_bytes()
    assert hashlib.sha256(data).hexdigest() == PORTABLE_EVAL_CSV_SHA256, data.decode()
    info = json.loads((portable_run / "versions.json").read_text())["machine"]
    assert info["math_mode"] == "portable" and info["mkl_cbwr"] == "COMPATIBLE"


def test_a_portable_run_is_not_resumed_in_the_fast_mode(portable_run):
    p = subprocess.run([sys.executable, str(TRAIN), "--resume", "--run-dir", str(portable_run)],
                       capture_output=True, text=True, env=_env(), timeout=300)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "trained in the portable math mode" in p.stderr and "--portable-math" in p.stderr
    p = subprocess.run([sys.executable, str(TRAIN), "--resume", "--run-dir", str(portable_run), "--portable-math"],
                       capture_output=True, text=True, env=_env(), timeout=300)
    assert p.returncode == 0 and "is finished" in p.stdout, p.stderr[-2000:]


@pytest.mark.parametrize("script", ["experiments/train.py", "experiments/ablation.py", "hpo/tune_reward.py",
                                    "hpo/compare_tuned.py"])
def test_every_script_documents_the_portable_flag(script):
    p = subprocess.run([sys.executable, str(ROOT / script), "--help"], capture_output=True, text=True, env=_env(),
                       timeout=120)
    assert p.returncode == 0 and "--portable-math" in p.stdout and "FV_PORTABLE_MATH" in p.stdout

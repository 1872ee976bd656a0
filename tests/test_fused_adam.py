"""The one-pass clipping-and-Adam kernel (fv_sb3.fused_adam): torch's floats, or torch's ops."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import torch as th

from fv_sb3 import fused_adam as fa

HAVE_TOOLS = shutil.which(os.environ.get("CC", "cc")) is not None and fa._vms_sqrt() is not None
"""a C compiler and MKL's sqrt: the kernel must then be in use (``make test`` on the suite's machines)"""

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def buffers(seed: int, sizes=(19075, 85505)):
    """Adam's state mid-run: parameters, gradients with zero and denormal entries, moments with zeros."""
    g = th.Generator().manual_seed(seed)
    out = []
    for n in sizes:
        p, grad = th.randn(n, generator=g), th.randn(n, generator=g) * 1e-2
        grad[::9] = 0.0
        grad[3::11] = 2e-39
        m, v = grad * 0.5, grad * grad * 1e-3
        v[: n // 5] = 0.0  # the moments of units whose gradient stayed zero
        out.append([p, grad, m, v])
    return [list(col) for col in zip(*out)]  # [params], [grads], [exp_avgs], [exp_avg_sqs]


def step(use_kernel: bool, seed: int, beta1: float, beta2: float, eps: float, flush: bool, steps: int = 4):
    bufs = buffers(seed)
    counters = [th.tensor(7.0) for _ in bufs[0]]
    th.set_flush_denormal(flush)
    try:
        for i in range(steps):
            coef = th.clamp((th.tensor(0.3 + i) + 1e-6).reciprocal() * 0.5, max=1.0)
            if use_kernel:
                fa.clip_adam_(*bufs, counters, [3e-4, 5e-4], beta1, beta2, eps, coef)
            else:
                fa._torch_ops(*bufs, counters, [3e-4, 5e-4], beta1, beta2, eps, coef)
    finally:
        th.set_flush_denormal(False)
    return [t for col in bufs for t in col] + counters


@pytest.mark.skipif(not HAVE_TOOLS, reason="needs a C compiler and a torch with MKL's vmsSqrt")
@pytest.mark.parametrize("beta1, beta2, eps", [(0.9, 0.999, 1e-5), (0.9, 0.999, 1e-8), (0.3, 0.99, 1e-6)])
@pytest.mark.parametrize("flush", [False, True])
def test_kernel_leaves_torchs_floats(beta1, beta2, eps, flush):
    """Every float of the parameters, gradients, moments and step counters, bit for bit (and lerp's
    other form, for a weight 1 - beta1 above 0.5)."""
    assert fa.kernel(beta1, beta2, eps) is not None
    ours, torchs = step(True, 5, beta1, beta2, eps, flush), step(False, 5, beta1, beta2, eps, flush)
    for a, b in zip(ours, torchs, strict=True):
        assert th.equal(a.view(th.int32), b.view(th.int32))
    assert not th.equal(ours[0], buffers(5)[0][0])  # something was updated


@pytest.mark.skipif(not HAVE_TOOLS, reason="needs a C compiler and a torch with MKL's vmsSqrt")
def test_a_kernel_that_differs_is_not_used(monkeypatch):
    """The check against torch's ops rejects a kernel one ulp off, and the op then runs torch's ops."""
    real = fa._run

    def off_by_one_ulp(fn, params, *args):
        real(fn, params, *args)
        params[0][0] = float(np.nextafter(np.float32(params[0][0]), np.float32(np.inf)))

    monkeypatch.setattr(fa, "_run", off_by_one_ulp)
    monkeypatch.setattr(fa, "_verified", {})
    assert fa.kernel(0.9, 0.999, 1e-5) is None
    for a, b in zip(step(True, 6, 0.9, 0.999, 1e-5, False), step(False, 6, 0.9, 0.999, 1e-5, False), strict=True):
        assert th.equal(a, b)


def test_with_several_torch_threads_the_op_is_torchs():
    """torch splits the buffers between threads, and only the calling thread flushes denormals."""
    th.set_num_threads(2)
    assert fa.kernel(0.9, 0.999, 1e-5) is None
    for flush in (False, True):
        for a, b in zip(step(True, 9, 0.9, 0.999, 1e-5, flush), step(False, 9, 0.9, 0.999, 1e-5, flush), strict=True):
            assert th.equal(a, b)


def test_without_a_compiler_the_op_is_torchs(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("FV_SB3_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(fa, "_state", {})
    monkeypatch.setattr(fa, "_verified", {})
    assert fa.kernel(0.9, 0.999, 1e-5) is None
    assert not any((tmp_path / "cache").glob("*.so"))
    for a, b in zip(step(True, 7, 0.9, 0.999, 1e-5, False), step(False, 7, 0.9, 0.999, 1e-5, False), strict=True):
        assert th.equal(a, b)


@pytest.mark.skipif(not HAVE_TOOLS, reason="needs a C compiler and a torch with MKL's vmsSqrt")
@pytest.mark.parametrize("flush", [False, True])
def test_the_check_leaves_denormal_flushing_as_it_was(monkeypatch, flush):
    monkeypatch.setattr(fa, "_verified", {})
    fa.kernel()  # loads the library
    lib = fa._state["lib"]
    th.set_flush_denormal(flush)
    try:
        before = lib.fp_state()
        assert fa.kernel(0.8, 0.99, 1e-7) is not None
        assert lib.fp_state() == before
    finally:
        th.set_flush_denormal(False)


@pytest.mark.filterwarnings("ignore:.*torch.jit.script.*is deprecated:DeprecationWarning")
def test_the_op_is_callable_from_torchscript():
    @th.jit.script
    def call(p: list[th.Tensor], g: list[th.Tensor], m: list[th.Tensor], v: list[th.Tensor], s: list[th.Tensor],
             coef: th.Tensor) -> None:
        th.ops.fv_sb3.clip_adam_(p, g, m, v, s, [1e-3], 0.9, 0.999, 1e-8, coef)

    a, b = buffers(8, sizes=(300,)), buffers(8, sizes=(300,))
    sa, sb = [th.tensor(0.0)], [th.tensor(0.0)]
    with th.no_grad():
        call(*a, sa, th.tensor(0.5))
    fa._torch_ops(*b, sb, [1e-3], 0.9, 0.999, 1e-8, th.tensor(0.5))
    assert float(sa[0]) == 1.0
    for x, y in zip([t for col in a for t in col] + sa, [t for col in b for t in col] + sb, strict=True):
        assert th.equal(x, y)


@pytest.mark.skipif(not HAVE_TOOLS, reason="needs a C compiler and a torch with MKL's vmsSqrt")
@pytest.mark.parametrize("spoil", ["float64", "strided", "short_moment"])
def test_the_kernel_refuses_buffers_it_would_misread(spoil):
    p, g, m, v = (col[0] for col in buffers(10, sizes=(64,)))
    if spoil == "float64":
        g = g.double()
    elif spoil == "strided":
        m = th.zeros(128)[::2]
    else:
        v = v[:63]
    with pytest.raises(ValueError, match="clip_adam_"):
        fa.clip_adam_([p], [g], [m], [v], [th.tensor(0.0)], [1e-3], 0.9, 0.999, 1e-8, th.tensor(1.0))

"""Gradient clipping's scaling and Adam's update in one pass of a small C kernel: torch's floats, bit for bit.

After :mod:`fv_sb3.scripted` took the Python interpreter out of the update, Adam was still ~0.33 ms
of a 2.5 ms minibatch here: :func:`fv_sb3.flat_adam.adam_foreach` runs nine elementwise ops, each a
pass over the 105k floats of the four buffers (parameters, gradients, moments), plus the clipping's
``mul_``. Its ``sqrt`` alone took 0.13 ms: MKL's square root, which ATen calls, is ~4x slower on
arrays with zeros, and late in a run 11-14% of the second moments are exact zeros (units whose
gradient is always zero). :func:`clip_adam_` does the same arithmetic per element in one pass, a
few thousand elements at a time so that they stay in the core's cache, and hands MKL a 1 where a
moment is +0, whose root it then takes as +0 (what MKL returns for it): on the buffers of a run's
200th update, 0.11 ms instead of 0.39 ms for torch's ops called from Python, and ~0.22 ms less per
minibatch inside the scripted epoch.

It gives torch's floats because it does per element exactly what torch's CPU kernels do, in the same
order and precision (float32, the scalars rounded from doubles as ATen does):
``g * coef`` (``mul_``); ``fma(1 - beta1, g - m, m)`` (``lerp_``'s vectorised form for a weight
below 0.5, ``fma(w - 1, g - m, g)`` above); ``fma((1 - beta2) * g, g, v * beta2)`` (``mul_`` then
``addcmul_``); ``sqrt`` through the same MKL function ATen calls (``vmsSqrt`` in high-accuracy mode,
which is not IEEE's correctly rounded ``sqrtf``: they differ in ~0.5% of the elements); ``s / bc2 +
eps`` (``div_``, ``add_``); ``p + (step_size * m) / d`` (``addcdiv_``). The step counters and the
bias corrections are the same double arithmetic as Python's.

Because "the same floats" depends on how this torch was built (MKL or not, its compiler's
contractions), nothing is taken on trust: :func:`kernel` compiles the C source with the machine's C
compiler (``$CC``, else ``cc``) into a cache (``$FV_SB3_CACHE``, else ``~/.cache/fv_sb3``), then
checks it against torch's ops on random buffers (odd sizes, zeros, denormals, with and without
denormal flushing, for the optimizer's own betas and eps) and is used only if every float of every
buffer is equal. Without a compiler, MKL's ``vmsSqrt`` or an exact match, or with more than one
torch thread (see :func:`kernel`), it returns None and the update runs torch's ops
(:class:`fv_sb3.algorithms.FastOnPolicyMixin`, ``fused_adam``). ``tests/test_fused_adam.py`` checks
the kernel on other buffers, and ``tests/test_train.py`` checks training runs that use it against
the Python loop and against stock SB3.

:func:`clip_adam_` is also the torch operator ``torch.ops.fv_sb3.clip_adam_``, so that TorchScript
(:func:`fv_sb3.scripted.ppo_epoch`) can call it.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import torch as th

from fv_sb3.flat_adam import adam_foreach

_CHUNK_FLOATS = 2048  # per pass of the kernel: 4 buffers x 8 KB + the square roots, inside L1/L2
_COMPILE_TIMEOUT_S = 60.0

_SOURCE = r"""
#include <math.h>
#if defined(__x86_64__) || defined(__i386__)
#include <xmmintrin.h>
unsigned fp_state(void) { return _mm_getcsr(); }  /* MXCSR: denormal flushing, as torch.set_flush_denormal sets it */
void set_fp_state(unsigned s) { _mm_setcsr(s); }
#else
unsigned fp_state(void) { return 0; }  /* torch.set_flush_denormal is x86-only: nothing to keep */
void set_fp_state(unsigned s) { (void)s; }
#endif
typedef void (*vsqrt_fn)(long long n, const float *a, float *r, long long mode);
#define CHUNK %(chunk)d

/* torch's clip_grad_norm_ scaling (g *= coef) and torch.optim.adam's foreach update, per element, for
   n_groups flat buffers with one learning rate each; see fv_sb3/fused_adam.py */
void clip_adam(int n_groups, float *const *params, float *const *grads, float *const *exp_avgs,
               float *const *exp_avg_sqs, float *const *steps, const long long *sizes, const double *lrs,
               double beta1, double beta2, double eps, float coef, vsqrt_fn vsqrt, long long mode) {
  float roots[CHUNK], tmp[CHUNK];
  const float w = (float)(1.0 - beta1), wm1 = w - 1.0f;  /* lerp_'s weight, and weight - 1 */
  const int small = fabsf(w) < 0.5f;
  const float b2 = (float)beta2, omb2 = (float)(1.0 - beta2), e = (float)eps;
  for (int k = 0; k < n_groups; k++) {
    steps[k][0] = steps[k][0] + 1.0f;
    const double step = (double)steps[k][0];
    const float step_size = (float)((lrs[k] / (1.0 - pow(beta1, step))) * -1.0);
    const float bc2 = (float)pow(1.0 - pow(beta2, step), 0.5);
    for (long long off = 0; off < sizes[k]; off += CHUNK) {
      const long long n = sizes[k] - off < CHUNK ? sizes[k] - off : CHUNK;
      float *restrict p = params[k] + off, *restrict g = grads[k] + off;
      float *restrict m = exp_avgs[k] + off, *restrict v = exp_avg_sqs[k] + off;
      if (small) {
        for (long long i = 0; i < n; i++) {
          const float gi = g[i] * coef;
          g[i] = gi;
          m[i] = fmaf(w, gi - m[i], m[i]);
          v[i] = fmaf(omb2 * gi, gi, v[i] * b2);
        }
      } else {
        for (long long i = 0; i < n; i++) {
          const float gi = g[i] * coef;
          g[i] = gi;
          m[i] = fmaf(wm1, gi - m[i], gi);
          v[i] = fmaf(omb2 * gi, gi, v[i] * b2);
        }
      }
      /* MKL's sqrt is ~4x slower on chunks with zeros (units whose gradient stays zero): it gets 1 for +0,
         whose root is +0. Tested on the bits: with denormals flushed, a denormal compares equal to 0 */
      const unsigned *restrict bits = (const unsigned *)v;
      for (long long i = 0; i < n; i++) tmp[i] = bits[i] == 0u ? 1.0f : v[i];
      vsqrt(n, tmp, roots, mode);
      for (long long i = 0; i < n; i++) {
        const float d = (bits[i] == 0u ? 0.0f : roots[i]) / bc2 + e;
        p[i] = p[i] + step_size * m[i] / d;
      }
    }
  }
}
"""
_VML_MODE = 0x2 | 0x100 | 0x140000  # VML_HA | VML_ERRMODE_IGNORE | VML_FTZDAZ_OFF: ATen's vml.h for vmsSqrt
_CFLAGS = ("-O3", "-shared", "-fPIC", "-ffp-contract=off", "-fno-math-errno")
_NATIVE = ("-march=native",) if platform.machine() in ("x86_64", "AMD64") else ()

_state: dict[str, object] = {}
_verified: dict[tuple[float, float, float], bool] = {}


def cache_dir() -> Path:
    """Where compiled kernels are kept: ``$FV_SB3_CACHE``, else ``$XDG_CACHE_HOME/fv_sb3`` or ``~/.cache/fv_sb3``."""
    if os.environ.get("FV_SB3_CACHE"):
        return Path(os.environ["FV_SB3_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fv_sb3"


def _cpu_signature() -> str:
    try:  # -march=native binaries are this CPU's: the model and its flags are part of the cache key
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "|".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags"))}))
    except OSError:
        return platform.processor()


def _compile() -> Path | None:
    source = _SOURCE % {"chunk": _CHUNK_FLOATS}
    cc = os.environ.get("CC", "cc")
    flags = (*_CFLAGS, *_NATIVE)
    key = hashlib.sha256("\0".join([source, cc, *flags, _cpu_signature()]).encode()).hexdigest()[:16]
    target = cache_dir() / f"clip_adam_{key}.so"
    if target.exists():
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            src, out = Path(tmp) / "clip_adam.c", Path(tmp) / "clip_adam.so"
            src.write_text(source)
            subprocess.run([cc, *flags, str(src), "-o", str(out), "-lm"], check=True, capture_output=True,
                           timeout=_COMPILE_TIMEOUT_S)
            os.replace(out, target)  # atomic: a concurrent worker sees the whole file or none
    except (OSError, subprocess.SubprocessError):
        return None
    return target


def _vms_sqrt() -> int | None:
    """Address of MKL's ``vmsSqrt`` in this torch, which ATen's ``sqrt`` calls on float32 CPU tensors."""
    lib = Path(th.__file__).parent / "lib" / "libtorch_cpu.so"
    try:
        return ctypes.cast(ctypes.CDLL(str(lib)).vmsSqrt, ctypes.c_void_p).value
    except (OSError, AttributeError):
        return None


def _load():
    """The compiled library's ``clip_adam`` (argument types set), or None; once per process."""
    if "fn" not in _state:
        fn = None
        sqrt = _vms_sqrt()
        path = _compile() if sqrt is not None else None
        try:
            lib = ctypes.CDLL(str(path)) if path is not None else None
            fn = None if lib is None else lib.clip_adam
        except (OSError, AttributeError):
            fn = None
        if fn is not None:
            lib.fp_state.restype, lib.set_fp_state.argtypes = ctypes.c_uint, [ctypes.c_uint]
            ptrs = ctypes.POINTER(ctypes.c_void_p)
            fn.restype = None
            fn.argtypes = [ctypes.c_int, ptrs, ptrs, ptrs, ptrs, ptrs, ctypes.POINTER(ctypes.c_longlong),
                           ctypes.POINTER(ctypes.c_double), ctypes.c_double, ctypes.c_double, ctypes.c_double,
                           ctypes.c_float, ctypes.c_void_p, ctypes.c_longlong]
            _state["lib"] = lib
        _state["fn"], _state["sqrt"] = fn, sqrt
    return _state["fn"]


def _torch_ops(params: list[th.Tensor], grads: list[th.Tensor], exp_avgs: list[th.Tensor],
               exp_avg_sqs: list[th.Tensor], steps: list[th.Tensor], lrs: list[float], beta1: float, beta2: float,
               eps: float, coef: th.Tensor) -> None:
    """What :func:`clip_adam_` computes, in torch's ops: the clipping's ``mul_``, then :func:`adam_foreach`."""
    for g in grads:
        g.mul_(coef)
    adam_foreach(params, grads, exp_avgs, exp_avg_sqs, steps, lrs, beta1, beta2, eps)


def _run(fn, params, grads, exp_avgs, exp_avg_sqs, steps, lrs, beta1, beta2, eps, coef: float) -> None:
    k = len(params)

    def ptrs(ts: list[th.Tensor]):
        return (ctypes.c_void_p * k)(*[t.data_ptr() for t in ts])

    sizes = (ctypes.c_longlong * k)(*[t.numel() for t in params])
    fn(k, ptrs(params), ptrs(grads), ptrs(exp_avgs), ptrs(exp_avg_sqs), ptrs(steps), sizes,
       (ctypes.c_double * k)(*lrs), beta1, beta2, eps, coef, _state["sqrt"], _VML_MODE)


def _matches_torch(fn, beta1: float, beta2: float, eps: float) -> bool:
    """Whether the kernel leaves every float of torch's ops on random buffers, over steps that reach
    zeros, denormals and a clipping coefficient below 1, with denormal flushing off and on."""
    gen = th.Generator().manual_seed(1234)
    sizes = (_CHUNK_FLOATS * 2 + 37, 5, 1)
    lib = _state["lib"]
    saved = lib.fp_state()  # the caller's denormal flushing, restored below
    try:
        for flush in (False, True) if th.set_flush_denormal(True) else (False,):
            th.set_flush_denormal(flush)
            a = [[th.randn(n, generator=gen), th.zeros(n), th.zeros(n), th.zeros(n)] for n in sizes]
            for x in a:  # moments that start denormal (flushing is on in the update, off when they were made)
                x[2][2::13], x[3][2::13] = -3e-39, 3e-39
            b = [[t.clone() for t in bufs] for bufs in a]
            sa, sb = ([th.tensor(0.0) for _ in sizes] for _ in range(2))
            lrs = [3e-4, 5e-4, 1e-2]
            for it in range(12):
                for x, y in zip(a, b):
                    grad = th.randn(x[0].numel(), generator=gen) * (1e-2 if it % 3 else 1e-20)
                    grad[it % 4 :: 5] = 0.0
                    grad[1::7] = 3e-39 if it > 5 else grad[1::7]  # denormal gradients
                    x[1].copy_(grad)
                    y[1].copy_(grad)
                coef = th.clamp((th.tensor(1.0 + it) + 1e-6).reciprocal() * 2.5, max=1.0)
                _torch_ops(*zip(*a), sa, lrs, beta1, beta2, eps, coef)  # type: ignore[arg-type]
                _run(fn, *zip(*b), sb, lrs, beta1, beta2, eps, float(coef))  # type: ignore[arg-type]
                for x, y in zip(a + [sa], b + [sb]):
                    if any(not th.equal(s.view(th.int32), t.view(th.int32)) for s, t in zip(x, y)):
                        return False
    finally:
        lib.set_fp_state(saved)
    return True


def kernel(beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
    """The compiled kernel if it gives torch's floats for these Adam hyperparameters here, else None.

    Only with one torch thread (the suite's default): torch splits a large buffer's elementwise ops
    between its threads, and ``torch.set_flush_denormal`` flushes in the calling thread only, so with
    several threads torch's own floats depend on which thread got which element.
    """
    if th.get_num_threads() != 1:
        return None
    fn = _load()
    if fn is None:
        return None
    key = (float(beta1), float(beta2), float(eps))
    if key not in _verified:
        _verified[key] = _matches_torch(fn, *key)
    return fn if _verified[key] else None


def clip_adam_(params: list[th.Tensor], grads: list[th.Tensor], exp_avgs: list[th.Tensor],
               exp_avg_sqs: list[th.Tensor], steps: list[th.Tensor], lrs: list[float], beta1: float, beta2: float,
               eps: float, coef: th.Tensor) -> None:
    """``grads *= coef``, then Adam's step (:func:`fv_sb3.flat_adam.adam_foreach`'s arguments), in one pass.

    Contiguous float32 CPU buffers; the kernel where :func:`kernel` accepts it, else torch's ops.
    """
    fn = kernel(beta1, beta2, eps)
    if fn is None:
        return _torch_ops(params, grads, exp_avgs, exp_avg_sqs, steps, lrs, beta1, beta2, eps, coef)
    _check_buffers(params, grads, exp_avgs, exp_avg_sqs, steps, lrs)  # the kernel trusts the pointers it gets
    _run(fn, params, grads, exp_avgs, exp_avg_sqs, steps, lrs, beta1, beta2, eps, float(coef))


def _check_buffers(params, grads, exp_avgs, exp_avg_sqs, steps, lrs) -> None:
    if not len(params) == len(grads) == len(exp_avgs) == len(exp_avg_sqs) == len(steps) == len(lrs):
        raise ValueError("clip_adam_: params, grads, exp_avgs, exp_avg_sqs, steps and lrs need one entry per buffer")
    for group in zip(params, grads, exp_avgs, exp_avg_sqs, steps):
        for t in group:
            if t.dtype != th.float32 or t.device.type != "cpu" or not t.is_contiguous():
                raise ValueError(f"clip_adam_: buffers must be contiguous float32 CPU tensors, got {t.dtype} on "
                                 f"{t.device} (contiguous: {t.is_contiguous()}); use torch.optim.Adam for others")
        if len({t.numel() for t in group[:4]}) != 1 or group[4].numel() != 1:
            raise ValueError("clip_adam_: a parameter, its gradient and its moments need the same size, its step one element")


_LIB = th.library.Library("fv_sb3", "DEF")  # noqa: TOR901 - an op of our own, for TorchScript's sake
_LIB.define("clip_adam_(Tensor(a!)[] params, Tensor(b!)[] grads, Tensor(c!)[] exp_avgs, Tensor(d!)[] exp_avg_sqs, "
            "Tensor(e!)[] steps, float[] lrs, float beta1, float beta2, float eps, Tensor coef) -> ()")
_LIB.impl("clip_adam_", clip_adam_, "CPU")

__all__ = ["cache_dir", "clip_adam_", "kernel"]

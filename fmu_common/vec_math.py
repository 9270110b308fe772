"""exp, log, power, sine and cosine as the native FMUs compute them (``fmu_common/native/vec_math.h``),
in numpy array arithmetic and in plain Python floats: the same bits on every machine.

numpy's own ``exp``, ``log``, ``power``, ``sin`` and ``cos`` follow its SIMD dispatch (an AVX-512 CPU
runs other code than an AVX2 one, and ``NPY_DISABLE_CPU_FEATURES`` switches it), and Python's
``math`` module calls the platform's libm (glibc, the MSVC runtime and Apple's differ in the last
bit). A plant whose cycle went through them gave other numbers on another CPU, and so other
identified models and networks. These functions use only operations IEEE 754 rounds correctly
(``+ - * /``, ``sqrt``, comparisons, ``frexp`` and ``ldexp``, which are exact, and integer bit
operations), each as a separate numpy ufunc or Python operation, so nothing can be contracted into
a fused multiply-add either. They are vec_math.h's algorithms operation for operation, so the
Python plant and its C twin share every transcendental bit for bit (``tests/test_vec_math.py``
compares both over the C check's arguments):

- ``exp``: Cody-Waite reduction by ln 2 in two parts and the degree-13 Taylor polynomial by Horner;
  2^k applied exactly (``ldexp`` rounds once, as the C's two exact powers do).
- ``log``: fdlibm's reduction to [sqrt(2)/2, sqrt(2)) (here by ``frexp``, the same split as the C's
  bit masks) and its polynomial Lg1..Lg7.
- ``power(a, b) = exp(b log a)`` (within a few ulp where |b ln a| is moderate, as vec_math.h's).
- ``sin``/``cos`` (scalar only): fdlibm's medium-size reduction and kernels.

Accuracy against glibc (measured by ``tests/test_vec_math.py`` on the C functions): exp, log, sin and
cos within 1 ulp. The array forms cost about 40 numpy operations per call, so callers batch
independent arguments into one call.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

__all__ = ["exp", "log", "power", "exp_s", "log_s", "power_s", "power_c", "log_c", "sin_s", "cos_s", "sincos_s"]

SHIFT = 6755399441055744.0  # 1.5 2^52: x + SHIFT - SHIFT rounds x to an integer
LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # ln 2, its first 32 bits: k LN2_HI is exact for |k| < 2^21
LN2_LO = 1.90821492927058770002e-10
EXP_LO, EXP_HI = -746.0, 710.0
#: the Taylor coefficients 1/13!, ..., 1/2!, 1, 1 of exp(r), highest first
EXP_C = (1.0 / 6227020800.0, 1.0 / 479001600.0, 1.0 / 39916800.0, 1.0 / 3628800.0, 1.0 / 362880.0,
         1.0 / 40320.0, 1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0)
_SHIFT_BITS = np.float64(SHIFT).view(np.int64)
LG1, LG2, LG3 = 6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01
LG4, LG5, LG6 = 2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01
LG7 = 1.479819860511658591e-01
#: m in [1, 2) is reduced to m / 2 from here on (vec_math.h: the mantissa's top 20 bits >= 0x6a09c)
_LOG_SPLIT = 1.0 + 0x6A09C / 2.0**20
_HALF_SPLIT = 0.5 * _LOG_SPLIT


def exp(x: np.ndarray) -> np.ndarray:
    """e^x elementwise, vec_math.h's ``vm_exp`` (NaN stays NaN, below -746 0, above 710 inf)."""
    v = np.minimum(np.maximum(x, EXP_LO), EXP_HI)
    t = v * LOG2E
    t += SHIFT
    kd = t - SHIFT
    r = v - kd * LN2_HI
    r -= kd * LN2_LO
    p = np.full_like(r, EXP_C[0])
    for c in EXP_C[1:]:
        p *= r
        p += c
    # t holds 1.5 2^52 + k: its bits minus those of 1.5 2^52 are k, exactly (no float-to-int cast of a NaN)
    return np.ldexp(p, (t.view(np.int64) - _SHIFT_BITS).astype(np.int32))


def _log_reduced(m, dk):
    """ln(m 2^dk) for m in [sqrt2/2, sqrt2): fdlibm's polynomial, for floats and arrays alike."""
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (w * (w * LG6 + LG4) + LG2)
    t2 = z * (w * (w * (w * LG7 + LG5) + LG3) + LG1)
    hfsq = 0.5 * f * f
    inner = s * (hfsq + (t2 + t1)) + dk * LN2_LO
    return dk * LN2_HI - ((hfsq - inner) - f)


def log(x: np.ndarray) -> np.ndarray:
    """ln x elementwise, vec_math.h's ``vm_log`` (0 -> -inf, negative -> NaN, inf and NaN kept)."""
    x = np.asarray(x, dtype=np.float64)
    m, e = np.frexp(x)  # x = m 2^e, m in [0.5, 1) (subnormals normalised, as the C's scaling by 2^54)
    low = m < _HALF_SPLIT
    m = np.where(low, m + m, m)  # in [sqrt2/2, sqrt2)
    y = _log_reduced(m, (e - low).astype(np.float64))
    bad = ~(x > 0.0) | (x == np.inf)
    if bad.any():
        y[bad] = np.where(x[bad] == 0.0, -np.inf, np.where(x[bad] == np.inf, np.inf, np.nan))
    return y


def power(a: np.ndarray, b: float | np.ndarray) -> np.ndarray:
    """a^b elementwise as exp(b log a), vec_math.h's ``vm_pow`` (a > 0)."""
    return exp(b * log(a))


def exp_s(x: float) -> float:
    """e^x of one float: ``exp`` in Python float arithmetic (the same bits)."""
    if x != x:
        return x
    v = x if x > EXP_LO else EXP_LO
    v = v if v < EXP_HI else EXP_HI
    kd = (v * LOG2E + SHIFT) - SHIFT
    r = (v - kd * LN2_HI) - kd * LN2_LO
    p = EXP_C[0]
    for c in EXP_C[1:]:
        p = p * r + c
    return math.ldexp(p, int(kd)) if kd < 1024.0 or p < 1.0 else math.inf


def log_s(x: float) -> float:
    """ln x of one float: ``log`` in Python float arithmetic (the same bits)."""
    if not x > 0.0 or x == math.inf:
        return -math.inf if x == 0.0 else (x if x == math.inf or x != x else math.nan)
    m, e = math.frexp(x)
    if m < _HALF_SPLIT:
        m += m
        e -= 1
    return _log_reduced(m, float(e))


def power_s(a: float, b: float) -> float:
    """a^b of one float (a > 0) as exp(b log a)."""
    return exp_s(b * log_s(a))


@lru_cache(maxsize=256)
def power_c(a: float, b: float) -> float:
    """``power_s`` of arguments that repeat (a model's constants): remembered."""
    return exp_s(b * log_s(a))


@lru_cache(maxsize=256)
def log_c(x: float) -> float:
    """``log_s`` of an argument that repeats: remembered."""
    return log_s(x)


def _sin_kernel(x: float, y: float) -> float:
    z = x * x
    w = z * z
    r = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04 + z * 2.75573137070700676789e-06) + z * w * (
        -2.50507602534068634195e-08 + z * 1.58969099521155010221e-10)
    v = z * x
    return x - ((z * (0.5 * y - v * r) - y) - v * -1.66666666666666324348e-01)


def _cos_kernel(x: float, y: float) -> float:
    z = x * x
    w = z * z
    r = z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03 + z * 2.48015872894767294178e-05)) + (
        w * w * (-2.75573143513906633035e-07 + z * (2.08757232129817482790e-09 + z * -1.13596475577881948265e-11)))
    hz = 0.5 * z
    u = 1.0 - hz
    return u + (((1.0 - u) - hz) + (z * r - x * y))


def _exponent(x: float) -> int:
    return math.frexp(x)[1] if x != 0.0 else -1074  # the C's biased exponent field, shifted (only differences used)


def sincos_s(x: float) -> tuple[float, float]:
    """(sin x, cos x) of one float, |x| < 1647099 (NaN beyond): vec_math.h's ``vm_sincos``."""
    if not abs(x) < 1647099.0:
        return math.nan, math.nan
    fn = (x * 6.36619772367581382433e-01 + SHIFT) - SHIFT
    ex = _exponent(x)
    r = x - fn * 1.57079632673412561417e00
    w = fn * 6.07710050650619224932e-11
    y0 = r - w
    if ex - _exponent(y0) > 16:  # cancelled: a second step
        t = r
        w = fn * 6.07710050630396597660e-11
        r = t - w
        w = fn * 2.02226624879595063154e-21 - ((t - r) - w)
        y0 = r - w
        if ex - _exponent(y0) > 49:  # and a third
            t = r
            w = fn * 2.02226624871116645580e-21
            r = t - w
            w = fn * 8.47842766036889956997e-32 - ((t - r) - w)
            y0 = r - w
    y1 = (r - y0) - w
    sk, ck = _sin_kernel(y0, y1), _cos_kernel(y0, y1)
    q = int(fn) & 3
    return ((sk, ck), (ck, -sk), (-sk, -ck), (-ck, sk))[q]


def sin_s(x: float) -> float:
    """sin x of one float (``sincos_s``)."""
    return sincos_s(x)[0]


def cos_s(x: float) -> float:
    """cos x of one float (``sincos_s``)."""
    return sincos_s(x)[1]

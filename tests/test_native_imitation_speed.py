"""The fast imitation step in C: vec_math.h's sigmoid and tanh against libm's, the exported
network's loops vectorised by the compiler in both builds (the baseline target and the AVX2 core
chosen at run time, neither with a fused multiply-add), and (slow) the C loop's median step time
against its 2 us target."""

from __future__ import annotations

import ctypes
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from controllers_fmu.imitation.core import default_weights_path
from cosim.fmubuild.build import c_compiler
from cosim.fmubuild.export_c import export_c

ROOT = Path(__file__).resolve().parents[1]
NATIVE = ROOT / "fmu_common" / "native"
HARNESS = ROOT / "benchmarks" / "bench_speed_harness.c"

#: vec_math.h's array functions beside the same expressions in libm, one value at a time
SHIM = r"""
#include <math.h>
#pragma GCC diagnostic ignored "-Wunused-function" /* vec_log */
#include "vec_math.h"
void v_sigmoid(const double *x, double *y, int n) { vec_sigmoid(x, y, n); }
void v_tanh(const double *x, double *y, int n) { vec_tanh(x, y, n); }
void l_sigmoid(const double *x, double *y, int n) { for (int i = 0; i < n; i++) y[i] = 1.0 / (1.0 + exp(-x[i])); }
void l_tanh(const double *x, double *y, int n) { for (int i = 0; i < n; i++) y[i] = tanh(x[i]); }
int simd(void) {
#ifdef IMPC_VEC_AVX2
    return vec_have_avx2();
#else
    return 0;
#endif
}
"""

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")


def cpu_has_avx2() -> bool:
    """Whether this (Linux) CPU has AVX2, read from /proc/cpuinfo; False elsewhere."""
    try:
        flags = next(ln for ln in open("/proc/cpuinfo") if ln.startswith("flags")).split()
    except (OSError, StopIteration):
        return False
    return "avx2" in flags


@pytest.fixture(scope="module")
def shim(tmp_path_factory):
    out = tmp_path_factory.mktemp("vecmath")
    (out / "shim.c").write_text(SHIM)
    so = out / "libshim.so"
    subprocess.run([c_compiler(), "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC", "-shared",
                    f"-I{NATIVE}", "-o", str(so), str(out / "shim.c"), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    assert lib.simd() == int(cpu_has_avx2())  # the fast path is the one under test where the CPU has it
    return lib


def _call(fn, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.empty_like(x) if out is None else out
    p = ctypes.POINTER(ctypes.c_double)
    fn(x.ctypes.data_as(p), y.ctypes.data_as(p), ctypes.c_int(x.size))
    return y


def _arguments() -> np.ndarray:
    """Dense over the gates' range, logarithmic from 1e-300 to 699 both signs, and the odd values."""
    rng = np.random.default_rng(3)
    mag = np.logspace(-300, np.log10(699.0), 20_001)
    return np.concatenate([np.linspace(-40.0, 40.0, 400_001), rng.uniform(-25.0, 25.0, 100_001), mag, -mag,
                           [0.0, -0.0, 19.0, 20.0, 21.0, -20.0, 700.0, -700.0, np.inf, -np.inf]])


@pytest.mark.parametrize("name", ["sigmoid", "tanh"])
def test_vec_sigmoid_and_tanh_within_a_few_ulp_of_libm(shim, name):
    """Over [-700, inf] (sigmoid; below, where its value is under 1e-304, exp's clamp takes over)
    and the whole line (tanh): relative difference to libm's expression at most 1e-14 (a few ulp;
    the target is 1e-12); the same signed zeros and limits at the infinities, NaN for NaN, and the
    same values for the last n mod 4 and in place (y == x)."""
    x = _arguments()
    got, want = _call(getattr(shim, f"v_{name}"), x), _call(getattr(shim, f"l_{name}"), x)
    rel = np.abs(got - want) / np.maximum(np.abs(want), np.finfo(float).tiny)
    print(f"vec_{name}: largest relative difference to libm {rel.max():.3g} over {x.size} arguments")
    assert rel.max() <= 1e-14, (x[np.argmax(rel)], rel.max())  # a few ulp; the target is 1e-12
    assert np.array_equal(np.signbit(got), np.signbit(want))
    for n in (1, 2, 3, 5, 7):  # the tails
        assert np.array_equal(_call(getattr(shim, f"v_{name}"), x[:n]), got[:n])
    inplace = x[:1001].copy()
    _call(getattr(shim, f"v_{name}"), inplace, out=inplace)
    assert np.array_equal(inplace, got[:1001])
    assert np.isnan(_call(getattr(shim, f"v_{name}"), np.array([np.nan, 1.0, np.nan, -1.0, np.nan]))[::2]).all()


def _function_asm(asm: str, name: str) -> str:
    m = re.search(rf"^{name}:\n(.*?)\.cfi_endproc", asm, re.S | re.M)
    assert m, f"{name} not found in the assembly"
    return m.group(1)


def _is_gcc() -> bool:
    cc = c_compiler()
    return cc is not None and "Free Software Foundation" in subprocess.run(
        [cc, "--version"], capture_output=True, text=True).stdout


@pytest.mark.skipif(not _is_gcc(), reason="the check reads GCC's assembly")
def test_network_loops_are_vectorised_in_both_builds(tmp_path):
    """The exported network compiled as the FMU is (its portable flags, no -march): the generic core's
    multiplications are packed SSE2 (mulpd), the AVX2 core's packed on ymm (vmulpd), and no fused
    multiply-add anywhere (contraction off: the two cores and every platform give the same bits)."""
    from cosim.fmubuild.build_native import PORTABLE_CFLAGS

    _h, c = export_c(default_weights_path(), tmp_path)
    asm = subprocess.run([c_compiler(), *PORTABLE_CFLAGS, "-S", "-o", "-", str(c)], check=True,
                         capture_output=True, text=True).stdout
    generic = _function_asm(asm, "core_generic")
    packed, scalar = len(re.findall(r"\bmulpd\b", generic)), len(re.findall(r"\bmulsd\b", generic))
    # the scalar ones are vec_math.h's exp and tanh polynomials, inlined (measured: 86 packed, 23 scalar)
    assert packed >= 60 and scalar <= 40, (packed, scalar)
    avx2 = _function_asm(asm, "core_avx2")
    mul_pd = len(re.findall(r"\bvmulpd\b[^\n]*%ymm", avx2))
    assert mul_pd >= 24, mul_pd
    assert not re.search(r"\bvfn?m(add|sub)\d+[ps]d\b", asm), "a fused multiply-add in the network's code"


@pytest.mark.slow
@pytest.mark.skipif(not cpu_has_avx2(), reason="the 2 us target is for x86-64 CPUs with AVX2")
def test_c_loop_median_step_within_2_us(tmp_path):
    """The C loop of benchmarks/bench_speed_harness.c over 20 000 random measurements: the median
    step time (each call timed; best of three runs, the machine is shared) at most 2 us."""
    _h, c = export_c(default_weights_path(), tmp_path)
    exe = tmp_path / "harness"
    subprocess.run([c_compiler(), "-std=c99", "-O2", "-I", str(tmp_path), "-o", str(exe), str(HARNESS), str(c), "-lm"],
                   check=True)
    rng = np.random.default_rng(5)
    rng.uniform([60, 60, 90, 50, 1000], [350, 350, 220, 900, 2400], size=(20_000, 5)).tofile(tmp_path / "in.f64")
    medians = []
    for _ in range(3):
        subprocess.run([str(exe), str(tmp_path / "in.f64"), str(tmp_path / "dt.f64")], check=True,
                       capture_output=True)
        medians.append(float(np.median(np.fromfile(tmp_path / "dt.f64"))) * 1e-3)
    print(f"C loop median step [us], three runs: {', '.join(f'{m:.3f}' for m in medians)}")
    assert min(medians) <= 2.0, medians


#: a few hundred steps of the exported network on inputs made up in C; prints the kernel and the last command
WIN_MAIN = r"""
#include <stdio.h>
#include <math.h>
#include "imitation_net.h"
int main(void) {
    impc_state s;
    double in[IMPC_N_IN], out[IMPC_N_OUT];
    impc_reset(&s);
    for (int k = 0; k < 500; k++) {
        in[0] = 200.0 + 120.0 * sin(0.05 * k);
        in[1] = in[0] - 30.0 * cos(0.11 * k);
        in[2] = 150.0 + 40.0 * sin(0.03 * k);
        in[3] = 300.0 + 200.0 * cos(0.07 * k);
        in[4] = 1500.0 + 400.0 * sin(0.01 * k);
        impc_step(&s, in, out);
    }
    printf("%s %.17g %.17g %.17g\n", impc_kernel(), out[0], out[1], out[2]);
    return 0;
}
"""


def test_win64_build_dispatches_under_wine_as_on_linux(tmp_path, wine_env):
    """The exported network and its run-time dispatch cross-compiled with MinGW-w64 (as the FMU's
    win64 DLL is) run under wine64: the same kernel as the Linux build on this CPU, the same
    commands bit for bit."""
    import os
    import shutil

    from cosim.fmubuild.build_native import MINGW, WIN_CFLAGS

    wine = shutil.which("wine64") or next((p for p in ("/usr/lib/wine/wine64",) if os.access(p, os.X_OK)), None)
    if shutil.which(MINGW) is None or wine is None:
        if os.environ.get("IMPC_REQUIRE_WINE") == "1":
            pytest.fail(f"IMPC_REQUIRE_WINE=1 but {MINGW} or wine64 is missing")
        pytest.skip(f"{MINGW} or wine64 not found")
    _h, c = export_c(default_weights_path(), tmp_path)
    (tmp_path / "main.c").write_text(WIN_MAIN)
    flags = [f for f in WIN_CFLAGS if f != "-shared"]
    subprocess.run([c_compiler(), *WIN_CFLAGS[:4], "-I", str(tmp_path), "-o", str(tmp_path / "lin"),
                    str(tmp_path / "main.c"), str(c), "-lm"], check=True)
    subprocess.run([MINGW, *flags, "-I", str(tmp_path), "-o", str(tmp_path / "win.exe"), str(tmp_path / "main.c"),
                    str(c)], check=True)
    lin = subprocess.run([str(tmp_path / "lin")], capture_output=True, text=True, check=True).stdout.split()
    env = {**os.environ, **wine_env}
    win = subprocess.run([wine, str(tmp_path / "win.exe")], capture_output=True, text=True, env=env, timeout=300,
                         check=True).stdout.split()
    print("linux64:", *lin, "\nwin64 under wine:", *win)
    assert win[0] == lin[0] == ("avx2" if cpu_has_avx2() else "generic"), (win, lin)
    assert win[1:] == lin[1:], (win, lin)

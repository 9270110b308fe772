"""vec_math.h, the native FMUs' own exp, log, pow, sin, cos, sigmoid and tanh: the same bits in
every build and on every platform, close to libm, and no libm transcendental function left in any
native FMU's binary.

tests/native/vm_check.c hashes each function's results over about 10^6 arguments (edges,
subnormals, infinities and NaN included) through the array functions (AVX2 where the CPU has it)
and the scalar ones. The hashes must be equal: the AVX2 and the scalar forms, the build with the
SIMD code compiled out (``-DIMPC_NO_SIMD``), a build for this CPU with every instruction it has
(``-march=native``: FMA included, contraction off as in the FMUs' flags) and, where MinGW-w64 and
wine64 are installed, the win64 build under wine with the x87 precision control at 53 and 64 bits."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

from cosim.fmubuild.build import build_any, c_compiler
from cosim.fmubuild.build_native import MINGW, PORTABLE_CFLAGS

ROOT = Path(__file__).resolve().parents[1]
NATIVE = ROOT / "fmu_common" / "native"
CHECK = ROOT / "tests" / "native" / "vm_check.c"
#: the largest distance to libm's in ulp each function may have (measured on glibc 2.36: exp, log, sin and
#: cos 1; the sigmoid, 1 / (1 + exp(-x)), 4; tanh 3; pow(x, 0.37) 5 over [1e-9, 1e9])
ULP = {"exp": 1, "log": 1, "sin": 1, "cos": 1, "sigmoid": 4, "tanh": 3, "pow": 8}
FMUS = ("EnginePlantNative", "BenchmarkECUNative", "ImitationMPCNative", "LinearMPCNative", "LpvMPCNative")
#: libm's functions whose last bit differs between implementations (what the FMUs must not call)
TRANSCENDENTAL = {f + s for f in ("exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "pow", "sin", "cos",
                                  "tan", "sincos", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "cbrt",
                                  "hypot", "erf", "erfc", "lgamma", "tgamma") for s in ("", "f", "l")}

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")


def _table(stdout: str) -> dict[str, tuple[str, str, float]]:
    rows = [ln.split() for ln in stdout.splitlines() if ln.strip()]
    return {r[0]: (r[1], r[2], float(r[3])) for r in rows}


def _build_and_run(tmp: Path, tag: str, extra: list[str]) -> dict[str, tuple[str, str, float]]:
    exe = tmp / f"vm_{tag}"
    subprocess.run([c_compiler(), *PORTABLE_CFLAGS, "-Wall", "-Wextra", "-pedantic", "-Werror", f"-I{NATIVE}",
                    *extra, "-o", str(exe), str(CHECK), "-lm"], check=True)
    return _table(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return _build_and_run(tmp_path_factory.mktemp("vm"), "libm", ["-DVM_CHECK_LIBM"])


def test_array_and_scalar_forms_equal_and_near_libm(reference):
    assert sorted(reference) == sorted(ULP)
    for name, (arr, scal, ulp) in reference.items():
        print(f"{name}: hash {arr}, largest distance to libm {ulp:.0f} ulp (bound {ULP[name]})")
        assert arr == scal, name
        assert ulp <= ULP[name], (name, ulp)


@pytest.mark.parametrize("flags", [["-DIMPC_NO_SIMD"], ["-march=native"], ["-O0"], ["-O3"]],
                         ids=["no-simd", "march-native", "O0", "O3"])
def test_every_build_gives_the_same_bits(reference, flags, tmp_path):
    got = _build_and_run(tmp_path, "b", flags)
    assert {k: v[:2] for k, v in got.items()} == {k: v[:2] for k, v in reference.items()}


def test_the_python_twin_gives_the_c_bits(tmp_path):
    """fmu_common/vec_math.py (the Python plant's exp, log, power, sin and cos) gives vec_math.h's scalar
    results bit for bit, its array and its float forms, on the first 65 536 arguments of each function
    (the edges, subnormals, zeros, infinities and NaN among them)."""
    import numpy as np

    from fmu_common import vec_math as vm

    exe = tmp_path / "vm_dump"
    subprocess.run([c_compiler(), *PORTABLE_CFLAGS, f"-I{NATIVE}", "-o", str(exe), str(CHECK), "-lm"], check=True)
    subprocess.run([str(exe), "dump", str(tmp_path)], check=True)
    forms = {"exp": (vm.exp, vm.exp_s), "log": (vm.log, vm.log_s),
             "pow": (lambda x: vm.power(x, 0.37), lambda x: vm.power_s(x, 0.37)),
             "sin": (None, vm.sin_s), "cos": (None, vm.cos_s)}

    def bits(y):
        b = np.asarray(y, dtype=np.float64).view(np.uint64).copy()
        b[np.isnan(np.asarray(y, dtype=np.float64))] = 0x7FF8000000000000  # any NaN
        return b

    for name, (array_form, float_form) in forms.items():
        raw = np.fromfile(tmp_path / f"{name}.f64", dtype=np.float64)
        x, want = raw[: raw.size // 2], raw[raw.size // 2 :]
        if name == "pow":  # the C compares pow where its argument is positive: the twin's domain
            keep = x > 0.0
            x, want = x[keep], want[keep]
        if array_form is not None:
            with np.errstate(all="ignore"):
                got = array_form(x)
            bad = np.flatnonzero(bits(got) != bits(want))
            assert bad.size == 0, (name, "array", x[bad[:5]], got[bad[:5]], want[bad[:5]])
        got_s = np.array([float_form(float(v)) for v in x[:8192]])
        bad = np.flatnonzero(bits(got_s) != bits(want[:8192]))
        assert bad.size == 0, (name, "float", x[bad[:5]], got_s[bad[:5]], want[bad[:5]])


def _wine() -> str | None:
    return shutil.which("wine64") or next((p for p in ("/usr/lib/wine/wine64",) if os.access(p, os.X_OK)), None)


def test_win64_under_wine_gives_the_same_bits_at_both_x87_precisions(reference, tmp_path, wine_env):
    if shutil.which(MINGW) is None or _wine() is None:
        if os.environ.get("IMPC_REQUIRE_WINE") == "1":
            pytest.fail(f"IMPC_REQUIRE_WINE=1 but {MINGW} or wine64 is missing")
        pytest.skip(f"{MINGW} or wine64 not found")
    exe = tmp_path / "vm.exe"
    subprocess.run([MINGW, *PORTABLE_CFLAGS, "-static", "-D__USE_MINGW_ANSI_STDIO=1", f"-I{NATIVE}", "-o", str(exe),
                    str(CHECK)], check=True)
    env = wine_env
    for bits in ("53", "64"):
        out = subprocess.run([_wine(), str(exe), bits], capture_output=True, text=True, env=env, timeout=300,
                             check=True).stdout
        assert {k: v[:2] for k, v in _table(out).items()} == {k: v[:2] for k, v in reference.items()}, bits


@pytest.mark.parametrize("name", FMUS)
def test_native_binaries_call_no_libm_transcendental(name, project_fmus, tmp_path):
    """The linux64 binary imports none of libm's transcendental functions (sqrt, fabs and fmax are
    exact and inlined or exact); the win64 DLL (MinGW, libm linked in statically) has x87 code only
    in the C runtime's printf formatting of long doubles and its FPU reset, none in a function of ours."""
    fmu = build_any(name, next(iter(project_fmus.values())).parent)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp_path)
    so = tmp_path / "binaries" / "linux64" / f"{name}.so"
    nm = shutil.which("nm")
    if nm:
        undef = subprocess.run([nm, "-D", "--undefined-only", str(so)], capture_output=True, text=True,
                               check=True).stdout
        imported = {ln.split()[-1].split("@")[0] for ln in undef.splitlines() if ln.strip()}
        assert not imported & TRANSCENDENTAL, imported & TRANSCENDENTAL
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    dll = tmp_path / "binaries" / "win64" / f"{name}.dll"
    if objdump and dll.exists():
        # the code only (-j .text): objdump -d also decodes data sections such as .ctors as instructions
        asm = subprocess.run([objdump, "-d", "-j", ".text", str(dll)], capture_output=True, text=True,
                             check=True).stdout
        where, fn = set(), None
        for ln in asm.splitlines():
            m = re.match(r"^[0-9a-f]+ <(.*)>:$", ln)
            if m:
                fn = m.group(1)
            elif fn and (fn.startswith((".ctors", ".dtors")) or fn in ("__CTOR_LIST__", "__DTOR_LIST__")):
                continue  # MinGW places the constructor tables (pointers, data) at the end of .text
            elif re.search(r"\tf(ld|st|mul|add|sub|div|2xm1|yl2x|sin|cos|scale|rndint|ild|ist|ninit|ldcw)\w* ", ln):
                where.add(fn)
        assert where <= {"__mingw_pformat", "__pformat_efloat", "__pformat_float", "__pformat_gfloat",
                         "__pformat_xldouble", "_fpreset", "fpreset"}, where
        assert "__mingw_pformat" in where, "the scan found no x87 code at all: is it still looking?"

"""The win64 binaries of the native FMUs: our C host (tests/native/chost.c) cross-compiled with
MinGW-w64 runs under wine64 and steps each native FMU's DLL 200 steps; the outputs equal those of
the linux64 binary stepped by the same host built for Linux, within 1e-12 (absolute, or relative
where the value is larger than 1); the LPV-MPC within 1e-6 (see ``TOL``).

Needs ``x86_64-w64-mingw32-gcc`` and ``wine64`` (Debian: ``apt-get install gcc-mingw-w64-x86-64
wine64``); without them the test is skipped, with the reason, unless ``IMPC_REQUIRE_WINE=1`` (set
by ``.ci/run``), where their absence fails it."""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description

from cosim.build import build_any, c_compiler
from cosim.build_native import MINGW

HERE = Path(__file__).parent
NATIVE = ("EnginePlantNative", "BenchmarkECUNative", "ImitationMPCNative", "LinearMPCNative", "LpvMPCNative")
#: the LPV-MPC's SVM-LPV model sums kernel terms that cancel to a part in ~1e9, so the last bit of libm's exp
#: (glibc's and the MinGW runtime's differ there) moves its commands by ~1e-7 (measured: 3e-7 after 200 steps)
TOL = {"LpvMPCNative": 1e-6}
#: real inputs set before initialisation (the rest keep their start values)
INPUTS = {
    "EnginePlantNative": {"fuel_mg": 45.0, "soi_deg_atdc": 0.0, "vgt_pct_open": 80.0, "speed_rpm": 1500.0},
    "BenchmarkECUNative": {"torque_ref_Nm": 200.0, "torque_Nm": 150.0, "p_man_kPa": 150.0, "speed_rpm": 1500.0},
    "ImitationMPCNative": {"torque_ref_Nm": 200.0, "torque_Nm": 150.0, "p_man_kPa": 140.0, "nox_ppm": 200.0,
                           "speed_rpm": 1500.0},
    "LinearMPCNative": {"torque_ref_Nm": 200.0, "torque_Nm": 150.0, "p_man_kPa": 140.0, "nox_ppm": 200.0,
                        "speed_rpm": 1500.0},
    "LpvMPCNative": {"torque_ref_Nm": 200.0, "torque_Nm": 150.0, "p_man_kPa": 140.0, "nox_ppm": 200.0,
                     "speed_rpm": 1500.0},
}


def _wine() -> str | None:
    return shutil.which("wine64") or next((p for p in ("/usr/lib/wine/wine64",) if os.access(p, os.X_OK)), None)


@pytest.fixture(scope="module")
def tools():
    missing = [n for n, p in ((MINGW, shutil.which(MINGW)), ("wine64", _wine())) if p is None]
    if missing:
        why = (f"{' and '.join(missing)} not found (apt-get install -y --no-install-recommends "
               "gcc-mingw-w64-x86-64 wine64)")
        if os.environ.get("IMPC_REQUIRE_WINE") == "1":
            pytest.fail(f"IMPC_REQUIRE_WINE=1 but {why}")
        pytest.skip(why)
    return _wine()


@pytest.fixture(scope="module")
def hosts(tools, tmp_path_factory):
    out = tmp_path_factory.mktemp("chosts")
    src = str(HERE / "native" / "chost.c")
    subprocess.run([c_compiler(), "-std=c99", "-O1", "-o", str(out / "chost"), src, "-ldl"], check=True)
    subprocess.run([MINGW, "-std=c99", "-O1", "-D__USE_MINGW_ANSI_STDIO=1", "-o", str(out / "chost.exe"), src],
                   check=True)
    return out / "chost", out / "chost.exe"


def _values(stdout: str) -> dict[int, float]:
    return {int(a): float(b) for a, b in (line.split("=") for line in stdout.split())}


def test_win64_binaries_under_wine_equal_linux64(tools, hosts, project_fmus, tmp_path):
    dest = next(iter(project_fmus.values())).parent
    env = {"WINEDEBUG": "-all", "WINEPREFIX": str(tmp_path / "wineprefix"), "PATH": os.environ.get("PATH", ""),
           "HOME": str(tmp_path)}
    for name in NATIVE:
        fmu = build_any(name, dest)
        where = tmp_path / name
        with zipfile.ZipFile(fmu) as z:
            assert f"binaries/win64/{name}.dll" in z.namelist(), f"{name}.fmu has no win64 binary"
            z.extractall(where)
        md = read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        outs = [str(v.valueReference) for v in md.modelVariables
                if v.causality == "output" and v.type == "Real" and v.name != "solve_time_ms"]
        args = [f"{vr[k]}={v!r}" for k, v in INPUTS[name].items()] + outs
        lin = subprocess.run([str(hosts[0]), str(where / "binaries" / "linux64" / f"{name}.so"),
                              (where / "resources").as_uri(), md.guid, "0.08", "200", *args],
                             capture_output=True, text=True, env={}, timeout=60)
        assert lin.returncode == 0, lin.stderr
        dll = "Z:" + str(where / "binaries" / "win64" / f"{name}.dll").replace("/", "\\")
        win = subprocess.run([tools, str(hosts[1]), dll, "file:///Z:" + str(where / "resources"), md.guid, "0.08",
                              "200", *args], capture_output=True, text=True, env=env, timeout=300)
        assert win.returncode == 0, win.stderr[-2000:]
        a, b = _values(lin.stdout), _values(win.stdout)
        assert sorted(a) == sorted(int(o) for o in outs) and sorted(b) == sorted(a)
        worst = max(abs(a[k] - b[k]) / max(1.0, abs(a[k])) for k in a)
        assert worst <= TOL.get(name, 1e-12), (name, worst, a, b)

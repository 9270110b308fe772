"""The win64 binaries of the native FMUs: our C host (tests/native/chost.c) cross-compiled with
MinGW-w64 runs under wine64 and steps each native FMU's DLL 1000 steps, once with the host's x87
precision control set to 53 bits and once to 64 (set after loading the DLL, before instantiating);
every output after every step, and every step's status, equal those of the linux64 binary stepped
by the same host built for Linux, bit for bit. The native FMUs compute every exp, log, power, sine
and cosine themselves (fmu_common/native/vec_math.h) with no fused multiply-add, so neither the
platform's libm (glibc's and MinGW's exp differ in the last bit; MinGW's runs on x87 and follows the
precision control) nor the host's floating-point state can change a result.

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

from cosim.fmubuild.build import build_any, c_compiler
from cosim.fmubuild.build_native import MINGW

HERE = Path(__file__).parent
NATIVE = ("EnginePlantNative", "BenchmarkECUNative", "ImitationMPCNative", "LinearMPCNative", "LpvMPCNative")
STEPS = 1000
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


def _run(cmd: list[str], env: dict[str, str]) -> list[str]:
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.split("\n")
    assert len([ln for ln in lines if ln]) == STEPS, r.stdout[-2000:]
    return lines


@pytest.mark.parametrize("name", NATIVE)
def test_win64_binaries_under_wine_equal_linux64_bit_for_bit(name, tools, hosts, project_fmus, tmp_path, wine_env):
    dest = next(iter(project_fmus.values())).parent
    env = {**wine_env, "CHOST_TRACE": "1"}
    fmu = build_any(name, dest)
    where = tmp_path / name
    with zipfile.ZipFile(fmu) as z:
        assert f"binaries/win64/{name}.dll" in z.namelist(), f"{name}.fmu has no win64 binary"
        z.extractall(where)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [("i" if v.type == "Integer" else "") + str(v.valueReference) for v in md.modelVariables
            if v.causality == "output" and v.type in ("Real", "Integer") and v.name != "solve_time_ms"]
    args = [f"{vr[k]}={v!r}" for k, v in INPUTS[name].items()] + outs
    lin = _run([str(hosts[0]), str(where / "binaries" / "linux64" / f"{name}.so"), (where / "resources").as_uri(),
                md.guid, "0.08", str(STEPS), *args], {"CHOST_TRACE": "1"})
    assert len(lin[0].split()) == 2 + len(outs), lin[0]
    dll = "Z:" + str(where / "binaries" / "win64" / f"{name}.dll").replace("/", "\\")
    for bits in ("53", "64"):
        win = _run([tools, str(hosts[1]), dll, "file:///Z:" + str(where / "resources"), md.guid, "0.08", str(STEPS),
                    *args], {**env, "CHOST_X87_PC": bits})
        diff = next((k for k, (a, b) in enumerate(zip(lin, win, strict=True)) if a != b), None)
        assert diff is None, (name, bits, lin[diff], win[diff])

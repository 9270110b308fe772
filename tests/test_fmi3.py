"""The native FMUs' FMI 3.0 twins (``<name>_fmi3.fmu``: the same model behind the layer's FMI 3.0
face, ``fmu_common/native/fmi3_cs.c``): valid for fmpy, the same variables as the FMI 2.0 FMU, the
same outputs bit for bit (one C host per version, tests/native/chost.c and chost3.c, 1000 steps
of each FMU, every output after every step and every status; a 10 000-cycle closed loop through
fmpy), the same refusals, FMU state and reset; the win64 DLL under wine at both x87 precisions and
the aarch64 binary under qemu-aarch64 equal the x86-64 Linux one bit for bit.

wine64 + MinGW-w64 and gcc-aarch64-linux-gnu + qemu-user are needed for the last two (Debian:
``apt-get install gcc-mingw-w64-x86-64 wine64 gcc-aarch64-linux-gnu libc6-dev-arm64-cross
qemu-user``); without them those tests are skipped, unless ``IMPC_REQUIRE_WINE=1`` /
``IMPC_REQUIRE_AARCH64=1`` (set by ``.ci/run``) make the absence a failure."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from cosim.fmubuild.build import build_any, c_compiler
from cosim.fmubuild.build_native import AARCH64, MINGW
from tests.test_native_wine import INPUTS, NATIVE, _wine

HERE = Path(__file__).parent
STEPS = 1000
QEMU = "qemu-aarch64"
AARCH64_SYSROOT = "/usr/aarch64-linux-gnu"

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def pairs(project_fmus):
    dest = next(iter(project_fmus.values())).parent
    return {n: (build_any(n, dest), build_any(f"{n}_fmi3", dest)) for n in NATIVE}


def _token(fmu: Path) -> str:
    md = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    return md.get("instantiationToken") or md.get("guid")


def _variables(fmu: Path) -> list[tuple]:
    md = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    out = []
    for v in md.find("ModelVariables"):
        if v.get("causality") == "independent":
            continue
        if v.tag == "ScalarVariable":
            t = next(iter(v))
            kind, start = {"Real": "Float64", "Integer": "Int32"}.get(t.tag, t.tag), t.get("start")
        else:
            kind = v.tag
            start = v.find("Start").get("value") if kind == "String" else v.get("start")
        out.append((v.get("name"), int(v.get("valueReference")), v.get("causality"), v.get("variability"),
                    v.get("initial"), kind, start, v.get("description")))
    return out


@pytest.mark.parametrize("name", NATIVE)
def test_fmi3_fmu_is_valid_and_has_the_fmi2_variables(name, pairs):
    fmu2, fmu3 = pairs[name]
    assert fmu3.name == f"{name}_fmi3.fmu"
    r = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu3)], capture_output=True, text=True)
    assert "No problems found" in r.stdout + r.stderr, r.stdout + r.stderr
    assert _variables(fmu3) == _variables(fmu2)
    md = read_model_description(str(fmu3))
    assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == name
    cs = ET.fromstring(zipfile.ZipFile(fmu3).read("modelDescription.xml")).find("CoSimulation")
    assert cs.get("canGetAndSetFMUState") == cs.get("canSerializeFMUState") == "true"
    names = zipfile.ZipFile(fmu3).namelist()
    for s in ("fmi3_cs.c", "fmi3_abi.h", "fmu_layer.c", "fmu_layer.h", "fmu_model.h", "vec_math.h",
              "buildDescription.xml"):
        assert f"sources/{s}" in names, s
    assert f"binaries/x86_64-linux/{name}.so" in names


def _outs(fmu: Path) -> list[str]:
    md = read_model_description(str(fmu))
    return [("i" if v.type in ("Integer", "Int32") else "") + str(v.valueReference) for v in md.modelVariables
            if v.causality == "output" and v.name != "solve_time_ms"]


def _extract(fmu: Path, where: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(where)
    return where


def _trace(cmd: list[str], env: dict[str, str] | None = None) -> list[str]:
    r = subprocess.run(cmd, capture_output=True, text=True, env={"CHOST_TRACE": "1", **(env or {})}, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [ln for ln in r.stdout.split("\n") if ln]
    assert len(lines) == STEPS, r.stdout[-1000:]
    return lines


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    out = tmp_path_factory.mktemp("chost3")
    subprocess.run([c_compiler(), "-std=c99", "-O1", "-o", str(out / "chost"), str(HERE / "native" / "chost.c"),
                    "-ldl"], check=True)
    subprocess.run([c_compiler(), "-std=c99", "-O1", "-o", str(out / "chost3"), str(HERE / "native" / "chost3.c"),
                    "-ldl"], check=True)
    return out


def _args(name: str, fmu: Path) -> list[str]:
    vr = {v.name: v.valueReference for v in read_model_description(str(fmu)).modelVariables}
    return [f"{vr[k]}={v!r}" for k, v in INPUTS[name].items()] + _outs(fmu)


def _first_difference(a: list[str], b: list[str]) -> tuple[str, str] | None:
    return next(((x, y) for x, y in zip(a, b, strict=True) if x != y), None)


@pytest.mark.parametrize("name", NATIVE)
def test_fmi3_equals_fmi2_bit_for_bit(name, pairs, hosts, tmp_path):
    fmu2, fmu3 = pairs[name]
    w2, w3 = _extract(fmu2, tmp_path / "2"), _extract(fmu3, tmp_path / "3")
    args = _args(name, fmu2)
    a = _trace([str(hosts / "chost"), str(w2 / "binaries" / "linux64" / f"{name}.so"), (w2 / "resources").as_uri(),
                _token(fmu2), "0.08", str(STEPS), *args])
    b = _trace([str(hosts / "chost3"), str(w3 / "binaries" / "x86_64-linux" / f"{name}.so"),
                str(w3 / "resources") + "/", _token(fmu3), "0.08", str(STEPS), *args])
    assert _first_difference(a, b) is None, _first_difference(a, b)


@pytest.mark.parametrize("name", NATIVE)
def test_win64_fmi3_under_wine_equals_linux_at_both_x87_precisions(name, pairs, hosts, tmp_path, wine_env):
    wine = _wine()
    if shutil.which(MINGW) is None or wine is None:
        if os.environ.get("IMPC_REQUIRE_WINE") == "1":
            pytest.fail(f"IMPC_REQUIRE_WINE=1 but {MINGW} or wine64 is missing")
        pytest.skip(f"{MINGW} or wine64 not found")
    fmu3 = pairs[name][1]
    w = _extract(fmu3, tmp_path / "w")
    exe = tmp_path / "chost3.exe"
    subprocess.run([MINGW, "-std=c99", "-O1", "-D__USE_MINGW_ANSI_STDIO=1", "-o", str(exe),
                    str(HERE / "native" / "chost3.c")], check=True)
    args = _args(name, fmu3)
    lin = _trace([str(hosts / "chost3"), str(w / "binaries" / "x86_64-linux" / f"{name}.so"),
                  str(w / "resources") + "/", _token(fmu3), "0.08", str(STEPS), *args])
    dll = "Z:" + str(w / "binaries" / "x86_64-windows" / f"{name}.dll").replace("/", "\\")
    env = wine_env
    for bits in ("53", "64"):
        win = _trace([wine, str(exe), dll, "Z:" + str(w / "resources").replace("/", "\\") + "\\", _token(fmu3),
                      "0.08", str(STEPS), *args], {**env, "CHOST_X87_PC": bits})
        assert _first_difference(lin, win) is None, (bits, _first_difference(lin, win))


@pytest.mark.parametrize("name", NATIVE)
def test_aarch64_binary_under_qemu_equals_x86_64(name, pairs, hosts, tmp_path):
    if shutil.which(AARCH64) is None or shutil.which(QEMU) is None:
        if os.environ.get("IMPC_REQUIRE_AARCH64") == "1":
            pytest.fail(f"IMPC_REQUIRE_AARCH64=1 but {AARCH64} or {QEMU} is missing")
        pytest.skip(f"{AARCH64} or {QEMU} not found (apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross "
                    "qemu-user)")
    fmu3 = pairs[name][1]
    w = _extract(fmu3, tmp_path / "a")
    so = w / "binaries" / "aarch64-linux" / f"{name}.so"
    assert so.exists(), f"{fmu3.name} has no aarch64-linux binary"
    exe = tmp_path / "chost3_aarch64"
    subprocess.run([AARCH64, "-std=c99", "-O1", "-o", str(exe), str(HERE / "native" / "chost3.c"), "-ldl"],
                   check=True)
    args = _args(name, fmu3)
    x86 = _trace([str(hosts / "chost3"), str(w / "binaries" / "x86_64-linux" / f"{name}.so"),
                  str(w / "resources") + "/", _token(fmu3), "0.08", str(STEPS), *args])
    arm = _trace([shutil.which(QEMU), "-L", AARCH64_SYSROOT, str(exe), str(so), str(w / "resources") + "/",
                  _token(fmu3), "0.08", str(STEPS), *args])
    assert _first_difference(x86, arm) is None, _first_difference(x86, arm)


# ---------------------------------------------------------------- through fmpy, as a Python host sees them
class _Pair:
    """One native FMU loaded twice through fmpy: its FMI 2.0 and its FMI 3.0 face."""

    def __init__(self, fmu2: Path, fmu3: Path, tmp: Path, strings: dict[str, str] | None = None) -> None:
        self.md2, self.md3 = read_model_description(str(fmu2)), read_model_description(str(fmu3))
        self.vr = {v.name: v.valueReference for v in self.md2.modelVariables}
        self.s2 = FMU2Slave(guid=self.md2.guid, unzipDirectory=str(_extract(fmu2, tmp / "p2")),
                            modelIdentifier=self.md2.coSimulation.modelIdentifier, instanceName="two")
        self.s3 = FMU3Slave(guid=self.md3.guid,
                            unzipDirectory=str(_extract(fmu3, tmp / "p3")),
                            modelIdentifier=self.md3.coSimulation.modelIdentifier, instanceName="three")
        self.s2.instantiate()
        self.s3.instantiate()
        self.s2.setupExperiment(startTime=0.0)
        self.s2.enterInitializationMode()
        self.s3.enterInitializationMode(startTime=0.0)
        for k, v in (strings or {}).items():
            self.s2.setString([self.vr[k]], [v])
            self.s3.setString([self.vr[k]], [v])
        self.s2.exitInitializationMode()
        self.s3.exitInitializationMode()

    def set(self, names: list[str], values: list[float]) -> None:
        vrs = [self.vr[n] for n in names]
        self.s2.setReal(vrs, values)
        self.s3.setFloat64(vrs, values)

    def step(self, t: float, h: float) -> None:
        self.s2.doStep(t, h)
        self.s3.doStep(t, h)

    def get(self, names: list[str]) -> tuple[list[float], list[float]]:
        vrs = [self.vr[n] for n in names]
        return self.s2.getReal(vrs), self.s3.getFloat64(vrs)

    def close(self) -> None:
        for s in (self.s2, self.s3):
            s.terminate()
            s.freeInstance()


PLANT_OUT = ["torque_Nm", "p_man_kPa", "nox_ppm"]
CMD = ["fuel_mg", "soi_deg_atdc", "vgt_pct_open"]


@pytest.mark.parametrize("ctrl", ["LpvMPCNative", "ImitationMPCNative", "BenchmarkECUNative", "LinearMPCNative"])
def test_closed_loop_through_fmpy_bit_identical_over_10000_cycles(ctrl, pairs, tmp_path):
    """The native plant with each native controller, 10 000 engine cycles at 1500 rpm on a seeded step
    reference, once through the FMI 2.0 FMUs and once through the FMI 3.0 ones: every command and
    plant output equal bit for bit on every cycle."""
    plant = _Pair(*pairs["EnginePlantNative"], tmp_path / "plant")
    c = _Pair(*pairs[ctrl], tmp_path / "ctrl")
    rng = np.random.default_rng(11)
    refs = np.repeat(rng.uniform(60.0, 350.0, 100), 100)
    ins = [n for n in ("torque_ref_Nm", "torque_Nm", "p_man_kPa", "nox_ppm", "speed_rpm") if n in c.vr]
    h = 120.0 / 1500.0
    plant.set(["speed_rpm"], [1500.0])
    y2 = y3 = plant.get(PLANT_OUT)[0]
    for k, ref in enumerate(refs):
        meas2 = {"torque_ref_Nm": ref, "speed_rpm": 1500.0, **dict(zip(PLANT_OUT, y2, strict=True))}
        meas3 = {"torque_ref_Nm": ref, "speed_rpm": 1500.0, **dict(zip(PLANT_OUT, y3, strict=True))}
        c.s2.setReal([c.vr[n] for n in ins], [meas2[n] for n in ins])
        c.s3.setFloat64([c.vr[n] for n in ins], [meas3[n] for n in ins])
        c.step(k * h, h)
        u2, u3 = c.get(CMD)
        assert u2 == u3, (k, u2, u3)
        plant.s2.setReal([plant.vr[n] for n in CMD], u2)
        plant.s3.setFloat64([plant.vr[n] for n in CMD], u3)
        plant.step(k * h, h)
        y2, y3 = plant.get(PLANT_OUT)
        assert y2 == y3, (k, y2, y3)
    plant.close()
    c.close()


def test_refusals_state_and_reset_as_in_fmi2(pairs, tmp_path):
    """A step before initialisation and a non-finite input are refused (Discard) by the FMI 3.0 face as by
    the 2.0 one, leaving nothing changed; getFMUState / setFMUState and the serialised state bring the
    plant back bit for bit; reset restores the start values."""
    fmu3 = pairs["EnginePlantNative"][1]
    md = read_model_description(str(fmu3))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU3Slave(guid=md.guid, unzipDirectory=str(_extract(fmu3, tmp_path / "x")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    msgs = []
    s.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: msgs.append((status, msg)))
    with pytest.raises(Exception, match="fmi3DoStep"):
        s.doStep(0.0, 0.08)  # before initialisation: Discard
    assert any(b"before exitInitializationMode" in m for _, m in msgs), msgs
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    s.setFloat64([vr["fuel_mg"], vr["speed_rpm"]], [45.0, 1500.0])
    for k in range(20):
        s.doStep(k * 0.08, 0.08)
    outs = [vr[n] for n in PLANT_OUT]
    state = s.getFMUState()
    blob = s.serializeFMUState(state)
    ahead = []
    for k in range(20, 40):
        s.doStep(k * 0.08, 0.08)
        ahead.append(s.getFloat64(outs))
    before_bad = s.getFloat64(outs)
    s.setFloat64([vr["fuel_mg"]], [float("nan")])
    with pytest.raises(Exception, match="fmi3DoStep"):
        s.doStep(40 * 0.08, 0.08)
    assert any(b"not a finite number" in m for _, m in msgs), msgs
    assert s.getFloat64(outs) == before_bad
    s.setFloat64([vr["fuel_mg"]], [45.0])
    for restore in (state, s.deserializeFMUState(blob)):
        s.setFMUState(restore)
        again = []
        for k in range(20, 40):
            s.doStep(k * 0.08, 0.08)
            again.append(s.getFloat64(outs))
        assert again == ahead
    s.reset()
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None and v.type == "Float64"}
    assert s.getFloat64([vr["fuel_mg"]]) == [start["fuel_mg"]]
    s.freeFMUState(state)
    s.terminate()
    s.freeInstance()


@pytest.mark.parametrize("name", NATIVE)
def test_fmusim_runs_the_fmi3_fmu_in_an_empty_environment(name, pairs, tmp_path):
    """Reference-FMUs' fmusim (FMI 3.0 mode), where ``IMPC_FMUSIM`` names its executable (it is built from its
    public sources, not installed here: docs/native-fmus.md says how): under ``env -i`` with a step of one
    engine cycle, exit 0, every FMI call OK, every output finite."""
    fmusim = os.environ.get("IMPC_FMUSIM")
    if not fmusim:
        pytest.skip("IMPC_FMUSIM (the path of a Reference-FMUs fmusim) is not set")
    fmu3 = pairs[name][1]
    out = tmp_path / "out.csv"
    r = subprocess.run(["env", "-i", fmusim, "--interface-type", "cs", "--output-interval", "0.08", "--stop-time",
                        "8", "--log-fmi-calls", "--output-file", str(out), str(fmu3)], capture_output=True, text=True,
                       timeout=300)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-2000:]
    calls = [ln for ln in log.splitlines() if "->" in ln]
    assert calls and all(ln.rstrip().endswith("-> OK") for ln in calls), [ln for ln in calls if "-> OK" not in ln]
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert len(data) == 101 and all(np.isfinite(data[n]).all() for n in data.dtype.names)


def test_the_master_runs_the_shipped_fmi3_scenario_as_its_fmi2_twin(project_fmus):
    """cosim/scenarios/fmi3/lpvmpc_native_1500.toml (the LPV-MPC and the plant in C, both FMI 3.0) through
    the master, and the same scenario on the FMI 2.0 FMUs: every recorded column equal bit for bit (the
    wall times aside)."""
    import dataclasses

    from cosim.sim.master import simulate
    from cosim.sim.scenario import load_scenario

    sc3 = load_scenario(Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "fmi3" /
                        "lpvmpc_native_1500.toml")
    assert {f.path for f in sc3.fmus} == {"LpvMPCNative_fmi3", "EnginePlantNative_fmi3"}
    sc2 = dataclasses.replace(sc3, fmus=[dataclasses.replace(f, path=f.path.removesuffix("_fmi3")) for f in sc3.fmus])
    r3, r2 = simulate(sc3, raise_on_error=True), simulate(sc2, raise_on_error=True)
    cols = [c for c in r3.data.columns if not c.endswith(("_ms", "time_ms"))]
    assert cols == [c for c in r2.data.columns if not c.endswith(("_ms", "time_ms"))]
    assert len(r3.data) == sc3.n_cycles
    assert [c for c in cols if not r3.data[c].equals(r2.data[c])] == []

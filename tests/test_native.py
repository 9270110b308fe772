"""ImitationMPCNative.fmu: the imitation network as C (``python -m cosim export-c``)
inside an FMI 2.0 FMU written in C, equal to the Python ImitationMPC.fmu, in hosts with no Python."""

from __future__ import annotations

import ctypes
import math
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from controllers_fmu.base import Measurement
from controllers_fmu.imitation.core import ImitationController, default_weights_path
from cosim.fmubuild.build import c_compiler
from cosim.fmubuild.build_native import PORTABLE_CFLAGS
from cosim.fmubuild.export_c import export_c
from cosim.sim.master import simulate
from cosim.sim.scenario import closed_loop_scenario
from tests.test_native_imitation_speed import cpu_has_avx2

#: the builds of the exported network: as shipped (the AVX2 core where the CPU has it, chosen at run
#: time) and with the SIMD code compiled out (the generic core: loops vectorised for the baseline
#: target), each with every warning an error; both with vec_math.h's exp and tanh, no FMA
BUILDS = {"dispatch": [], "generic": ["-DIMPC_NO_SIMD"]}


@pytest.fixture(scope="module", params=sorted(BUILDS))
def net_lib(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("impc")
    h, c = export_c(default_weights_path(), out)
    assert "SHA-256" in h.read_text() and "static const double WG[" in c.read_text()
    assert (out / "vec_math.h").is_file()  # the folder compiles on its own
    so = out / "libnet.so"
    subprocess.run([c_compiler(), *PORTABLE_CFLAGS, "-pedantic", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared",
                    *BUILDS[request.param], "-o", str(so), str(c), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    lib.impc_kernel.restype = ctypes.c_char_p
    want = b"avx2" if request.param == "dispatch" and cpu_has_avx2() else b"generic"
    assert lib.impc_kernel() == want
    return lib


class _State(ctypes.Structure):
    _fields_ = [("h", ctypes.c_double * 32), ("c", ctypes.c_double * 32)]


def _worst_difference_to_numpy(lib, steps: int) -> float:
    """Random measurements (incl. far out of range), ``steps`` of them from the zero state: the
    largest difference of the C step's commands and (h, c) to ImitationController.step's."""
    s = _State()
    lib.impc_reset(ctypes.byref(s))
    py = ImitationController(default_weights_path())
    rng = np.random.default_rng(1)
    u, y = (ctypes.c_double * 5)(), (ctypes.c_double * 3)()
    worst = 0.0
    for k in range(steps):
        ref, tq, p, nox, n = rng.uniform([0, 0, 80, 0, 900], [420, 420, 260, 1200, 2600])
        if k % 500 == 7:
            tq, nox = 1e5, -50.0  # clipped to the physical ranges by both
        u[:] = [ref, tq, p, nox, n]
        lib.impc_step(ctypes.byref(s), u, y)
        c = py.step(Measurement(torque_ref_Nm=ref, torque_Nm=tq, p_man_kPa=p, nox_ppm=nox, speed_rpm=n))
        st = py.get_state()
        worst = max(worst, *(abs(a - b) for a, b in zip(y, (c.fuel_mg, c.soi_deg_atdc, c.vgt_pct_open),
                                                           strict=True)),
                    float(np.max(np.abs(np.asarray(s.h) - st["h"]))), float(np.max(np.abs(np.asarray(s.c) - st["c"]))))
    return worst


def test_exported_c_equals_the_numpy_core(net_lib):
    """2000 random steps: each build's commands and state equal ImitationController.step's to 1e-9."""
    worst = _worst_difference_to_numpy(net_lib, 2000)
    assert worst < 1e-9, worst
    bad = (ctypes.c_double * 32)(*([math.nan] * 32))
    assert net_lib.impc_set_state(ctypes.byref(_State()), bad, bad) == -1


def test_the_two_builds_give_the_same_bits(tmp_path):
    """The AVX2 core and the generic one (SIMD compiled out) over 2000 random steps from the zero
    state: the same commands and state, bit for bit (the same operations in the same order)."""
    _h, c = export_c(default_weights_path(), tmp_path)
    libs = []
    for tag, flags in BUILDS.items():
        so = tmp_path / f"lib{tag}.so"
        subprocess.run([c_compiler(), *PORTABLE_CFLAGS, "-fPIC", "-shared", *flags, "-o", str(so), str(c), "-lm"],
                       check=True)
        libs.append(ctypes.CDLL(str(so)))
    rng = np.random.default_rng(2)
    states = [_State() for _ in libs]
    for lib, st in zip(libs, states, strict=True):
        lib.impc_reset(ctypes.byref(st))
    u, ys = (ctypes.c_double * 5)(), [(ctypes.c_double * 3)() for _ in libs]
    for _ in range(2000):
        u[:] = rng.uniform([0, 0, 80, 0, 900], [420, 420, 260, 1200, 2600]).tolist()
        for lib, st, y in zip(libs, states, ys, strict=True):
            lib.impc_step(ctypes.byref(st), u, y)
        assert bytes(ys[0]) == bytes(ys[1])
        assert bytes(states[0]) == bytes(states[1])


@pytest.mark.slow
def test_exported_c_equals_the_numpy_core_over_20000_steps(net_lib):
    worst = _worst_difference_to_numpy(net_lib, 20_000)
    print(f"{net_lib.impc_kernel().decode()}: largest difference to numpy over 20 000 steps {worst:.3g}")
    assert worst < 1e-9, worst


def test_native_fmu_validates_and_carries_its_sources(native_fmu, project_fmus):
    r = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(native_fmu)], capture_output=True, text=True)
    assert "No problems found" in r.stdout + r.stderr, r.stdout + r.stderr
    names = zipfile.ZipFile(native_fmu).namelist()
    for s in ("imitation_model.c", "fmi2_cs.c", "fmu_layer.c", "fmu_model.h", "imitation_net.c", "imitation_net.h",
              "fmu_vars.h", "fmi2_abi.h", "buildDescription.xml"):
        assert f"sources/{s}" in names
    md, ref = read_model_description(str(native_fmu)), read_model_description(str(project_fmus["ImitationMPC"]))
    sig = [(v.name, v.valueReference, v.causality, v.variability, v.type, v.start, v.description)
           for v in md.modelVariables]
    # the same variables as the Python FMU less its ``network`` parameter (the C network is compiled in)
    assert sig == [(v.name, v.valueReference, v.causality, v.variability, v.type, v.start, v.description)
                   for v in ref.modelVariables if v.name != "network"]
    assert "network" in {v.name for v in ref.modelVariables}
    assert md.coSimulation.modelIdentifier == "ImitationMPCNative" and not md.coSimulation.needsExecutionTool


def test_binary_needs_no_python(native_fmu, tmp_path):
    with zipfile.ZipFile(native_fmu) as z:
        z.extractall(tmp_path)
    so = tmp_path / "binaries" / "linux64" / "ImitationMPCNative.so"
    deps = subprocess.run(["ldd", str(so)], capture_output=True, text=True).stdout
    # libc only: vec_math.h's own exp and tanh leave nothing for libm to supply
    assert "python" not in deps and "libc" in deps and "libm" not in deps, deps


def _chost(exe, where, guid, env=None, steps=200):
    return subprocess.run([str(exe), str(where / "binaries" / "linux64" / "ImitationMPCNative.so"),
                           (where / "resources").as_uri(), guid, "0.08", str(steps), "5", "6", "7"],
                          capture_output=True, text=True, env=env or {}, timeout=60)


def test_plain_c_host_with_clean_environment(chost, native_fmu, tmp_path):
    with zipfile.ZipFile(native_fmu) as z:
        z.extractall(tmp_path)
    guid = read_model_description(str(native_fmu)).guid
    r = _chost(chost, tmp_path, guid)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.split()) == 3
    r = _chost(chost, tmp_path, guid, {"CHOST_NO_FREE": "1"})
    assert r.returncode == 0, r.stderr
    # a wrong GUID is refused; the '%' in it reaches the host's printf-style logger escaped
    r = _chost(chost, tmp_path, "bad%s%n%d")
    assert r.returncode == 3 and "bad%s%n%d" in r.stderr, r.stderr


def _slave(path, name="x"):
    md = read_model_description(str(path))
    from fmpy import extract

    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    f.instantiate(loggingOn=True)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    return f, {v.name: v.valueReference for v in md.modelVariables}


def test_bad_input_is_discarded_and_the_state_untouched(native_fmu):
    fz, vr = _slave(native_fmu, "fz")
    tw, _ = _slave(native_fmu, "tw")
    ins = [vr[n] for n in ("torque_ref_Nm", "torque_Nm", "p_man_kPa", "nox_ppm", "speed_rpm")]
    outs = [vr[n] for n in ("fuel_mg", "soi_deg_atdc", "vgt_pct_open")]
    good = [200.0, 150.0, 140.0, 200.0, 1500.0]
    for f in (fz, tw):
        f.setReal(ins, good)
        f.doStep(0.0, 0.08)
    before = fz.getReal(outs)
    fz.setReal(ins, [200.0, math.nan, 140.0, 200.0, 1500.0])
    raw = fz._functions  # fmpy's unchecked ctypes functions (return the status)
    st = raw["fmi2DoStep"](fz.component, 0.08, 0.08, 1)
    assert st == 2  # fmi2Discard
    assert fz.getReal(outs) == before
    for bad_h in (0.0, -0.08, math.nan):
        assert raw["fmi2DoStep"](fz.component, 0.08, bad_h, 1) == 2
    assert raw["fmi2SetReal"](fz.component, (ctypes.c_uint * 1)(outs[0]), 1, (ctypes.c_double * 1)(5.0)) == 1
    got = (ctypes.c_double * 1)(0.0)
    assert raw["fmi2GetReal"](fz.component, (ctypes.c_uint * 1)(999), 1, got) == 1 and math.isnan(got[0])
    assert raw["fmi2SetReal"](fz.component, (ctypes.c_uint * 1)(999), 1, (ctypes.c_double * 1)(5.0)) == 1
    for f in (fz, tw):
        f.setReal(ins, good)
        f.doStep(0.08, 0.08)
    assert fz.getReal(outs) == tw.getReal(outs)  # the rejected calls left no trace
    saved = fz.getFMUState()
    good2 = [320.0, 250.0, 180.0, 300.0, 1500.0]
    for f in (fz, tw):
        f.setReal(ins, good2)
        f.doStep(0.16, 0.08)
    want = tw.getReal(outs)
    fz.setFMUState(saved)  # back to before that step: redoing it gives the same numbers
    fz.setReal(ins, good2)
    fz.doStep(0.16, 0.08)
    assert fz.getReal(outs) == want
    restored = fz.deSerializeFMUstate(fz.serializeFMUstate(saved))
    fz.freeFMUState(saved)
    fz.setFMUState(restored)
    fz.setReal(ins, good2)
    fz.doStep(0.16, 0.08)
    assert fz.getReal(outs) == want
    fz.freeFMUState(restored)
    for f in (fz, tw):
        f.terminate()
        f.freeInstance()


@pytest.mark.parametrize("speed", [1200.0, 1500.0, 1800.0])
def test_closed_loop_commands_equal_the_python_fmu(project_fmus, native_fmus, speed):
    """10 000 closed-loop cycles with the plant: the native FMU's commands equal ImitationMPC.fmu's to
    1e-9. The plant is EnginePlantNative, the Python plant's bit-identical twin (test_native_twins), which
    steps in microseconds instead of a third of a millisecond."""
    runs = {}
    for name, path in (("py", project_fmus["ImitationMPC"]), ("c", native_fmus["ImitationMPCNative"])):
        sc = closed_loop_scenario(str(path), speed, 10_000, seed=11, plant=str(native_fmus["EnginePlantNative"]),
                         plant_parameters={"noise_on": False})
        res = simulate(sc)
        assert res.ok, res.error
        runs[name] = res.data
    for col in ("ctrl.fuel_mg", "ctrl.soi_deg_atdc", "ctrl.vgt_pct_open", "plant.torque_Nm"):
        diff = np.max(np.abs(runs["py"][col].to_numpy() - runs["c"][col].to_numpy()))
        assert diff <= 1e-9, (col, diff)

"""EnginePlantNative and BenchmarkECUNative (C) held equal to their Python twins EnginePlant.fmu and
BenchmarkECU.fmu: the same variables, and the same numbers and the same fmi2 status on random
open-loop steps over the whole input box (saturation, boundaries, bad inputs and step sizes) and in
closed loops with every controller. The plants are equal bit for bit (both compute every exp, log
and power with vec_math's functions, the same operations in the same order); elsewhere every output
is held within 1e-9, absolute, or relative where the value is larger than 1. The long versions
(20 000 random steps, 10 000-cycle loops) are marked slow."""

from __future__ import annotations

import ctypes
import math
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from cosim.fmubuild.build import build_any
from cosim.sim.master import simulate
from cosim.sim.scenario import TRANSIENT_SPEED, closed_loop_scenario
from fmu_common.signals import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, PLANT_INPUTS
from fmus.engine import PLANT_OUTPUTS

TOL = 1e-9
NATIVE = {"EnginePlantNative": "EnginePlant", "BenchmarkECUNative": "BenchmarkECU"}


@pytest.fixture(scope="module")
def natives(project_fmus):
    dest = next(iter(project_fmus.values())).parent
    out = {name: build_any(name, dest) for name in NATIVE}
    assert all(out.values()), "a C compiler is needed to build the native FMUs"
    return out


def _diff(a: float, b: float) -> float:
    """Distance of a from b: absolute, relative where |b| > 1 (inf where one is not finite)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return 0.0 if a == b else math.inf
    return abs(a - b) / max(1.0, abs(b))


class Raw:
    """One FMU instance through fmpy's raw functions: every call returns its fmi2 status."""

    def __init__(self, path, name, params=None):
        md = read_model_description(str(path))
        self.md = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.f.instantiate(loggingOn=False)
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        for k, v in (params or {}).items():
            {"Real": self.f.setReal, "Integer": self.f.setInteger, "Boolean": self.f.setBoolean}[self.types[k]](
                [self.vr[k]], [v])
        self.f.exitInitializationMode()
        self.raw = self.f._functions

    def set(self, names, values):
        vrs = (ctypes.c_uint * len(names))(*(self.vr[n] for n in names))
        return self.raw["fmi2SetReal"](self.f.component, vrs, len(names), (ctypes.c_double * len(names))(*values))

    def get(self, names):
        return self.f.getReal([self.vr[n] for n in names])

    def step(self, t, h):
        return self.raw["fmi2DoStep"](self.f.component, t, h, 1)

    def close(self):
        self.f.terminate()
        self.f.freeInstance()


def test_native_variables_are_the_twins(natives, project_fmus):
    """Same names, value references, causalities, variabilities, types, start values and
    descriptions (the units are in the descriptions) as the Python FMU; fmpy validates it; it
    carries its sources and a linux64 binary that needs no Python."""
    for name, twin in NATIVE.items():
        md, ref = read_model_description(str(natives[name])), read_model_description(str(project_fmus[twin]))
        def sig(m):
            return [(v.name, v.valueReference, v.causality, v.variability, v.type, v.start, v.initial,
                     v.description) for v in m.modelVariables]
        assert sig(md) == sig(ref)
        assert [(u.variable.name, u.dependencies) for u in md.outputs] == [
            (u.variable.name, u.dependencies) for u in ref.outputs]
        assert md.coSimulation.modelIdentifier == name and not md.coSimulation.needsExecutionTool
        assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
        r = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(natives[name])], capture_output=True,
                           text=True)
        assert "No problems found" in r.stdout + r.stderr, r.stdout + r.stderr
        names = zipfile.ZipFile(natives[name]).namelist()
        for s in ("fmi2_cs.c", "fmu_layer.c", "fmu_layer.h", "fmu_model.h", "fmi2_abi.h", "fmu_vars.h",
                  "buildDescription.xml"):
            assert f"sources/{s}" in names
    src = zipfile.ZipFile(natives["EnginePlantNative"]).read("sources/engine_params.h").decode()
    assert "SHA-256" in src and "static const double air_v_im_m3" in src
    src = zipfile.ZipFile(natives["BenchmarkECUNative"]).read("sources/benchmark_maps.h").decode()
    assert "benchmark_maps.json, SHA-256" in src


def _plant_case(rng: np.random.Generator, k: int) -> tuple[list[float], float]:
    """Random plant inputs over and beyond the input box, with boundaries, bad inputs and odd steps."""
    lo = np.array([-10.0, -35.0, -5.0, 400.0])
    hi = np.array([130.0, 25.0, 105.0, 3200.0])
    u = list(rng.uniform(lo, hi))
    r = rng.random()
    if r < 0.05:  # exactly on a saturation boundary
        j = int(rng.integers(4))
        u[j] = [(0.0, 120.0), (-30.0, 20.0), (0.0, 100.0), (500.0, 3000.0)][j][int(rng.integers(2))]
    elif r < 0.08:  # a bad input: not finite, huge, or a speed <= 0
        j = int(rng.integers(4))
        u[j] = [math.nan, math.inf, -math.inf, 1e300, -1e300][int(rng.integers(5))]
        if rng.random() < 0.3:
            u[3] = [0.0, -1500.0][int(rng.integers(2))]
    h = 120.0 / u[3] if math.isfinite(u[3]) and u[3] > 0 else 0.08
    r = rng.random()
    if r < 0.05:
        h *= [0.5, 2.0, 3.7][int(rng.integers(3))]  # not one engine cycle: air path over the step
    elif r < 0.07:
        h = [0.0, -0.08, math.nan, math.inf][int(rng.integers(4))]
    return u, h


def _run_open_loop_plant(natives, project_fmus, n_steps, seed=5, params=None):
    c, py = Raw(natives["EnginePlantNative"], "c", params), Raw(project_fmus["EnginePlant"], "py", params)
    outs = list(PLANT_OUTPUTS)
    worst, statuses, t = 0.0, {0: 0, 2: 0}, 0.0
    assert c.get(outs) == py.get(outs)  # the initial outputs, bit for bit
    rng = np.random.default_rng(seed)
    for k in range(n_steps):
        u, h = _plant_case(rng, k)
        before = c.get(outs)
        c.set(PLANT_INPUTS, u)
        py.set(PLANT_INPUTS, u)
        sc, sp = c.step(t, h), py.step(t, h)
        assert sc == sp, (k, u, h, sc, sp)
        statuses[sc] = statuses.get(sc, 0) + 1
        got, want = c.get(outs), py.get(outs)
        if sc != 0:
            assert got == before, (k, "a refused step changed the outputs")
        assert got == want, (k, u, h, [(o, a, b) for o, a, b in zip(outs, got, want, strict=True) if a != b])
        d = max(_diff(a, b) for a, b in zip(got, want, strict=True))
        assert d <= TOL, (k, u, h, d, outs[int(np.argmax([_diff(a, b) for a, b in zip(got, want, strict=True)]))])
        worst = max(worst, d)
        if sc == 0:
            t += h
    c.close()
    py.close()
    return worst, statuses


def test_plant_random_open_loop_steps_equal_the_python_plant(natives, project_fmus):
    """2000 random steps over the input box (and beyond: saturation), the boundaries, NaN/inf/huge
    inputs, speed <= 0, zero/negative/non-finite and non-cycle step sizes: the same status on every
    step, a refused step leaves the state untouched (the next steps still agree), every output equal bit for bit."""
    worst, statuses = _run_open_loop_plant(natives, project_fmus, 2000)
    assert statuses[2] > 20 and statuses[0] > 1500, statuses  # the bad cases were exercised
    assert worst <= TOL


#: an engine far from the nominal one: every variation parameter and the ambient ones moved
VARIED_ENGINE = {"injector_delivery_factor": 1.07, "soi_offset_deg": -1.5, "turbo_efficiency_factor": 0.88,
                 "friction_factor": 1.2, "ignition_delay_factor": 1.3, "torque_sensor_gain": 0.97,
                 "torque_sensor_offset_Nm": 5.0, "p_man_sensor_gain": 1.02, "p_man_sensor_offset_kPa": -2.0,
                 "nox_sensor_gain": 0.9, "nox_sensor_offset_ppm": 10.0, "p_amb_kPa": 80.0, "T_amb_K": 260.0}


def test_plant_random_open_loop_steps_equal_the_python_plant_on_a_varied_engine(natives, project_fmus):
    """The same 2000-step check on an engine with every variation parameter away from nominal."""
    worst, statuses = _run_open_loop_plant(natives, project_fmus, 2000, seed=8, params=VARIED_ENGINE)
    assert statuses[2] > 20 and statuses[0] > 1500, statuses
    assert worst <= TOL


@pytest.mark.slow
def test_plant_random_open_loop_steps_equal_the_python_plant_long(natives, project_fmus):
    worst, statuses = _run_open_loop_plant(natives, project_fmus, 20_000, seed=6)
    print(f"20000 random open-loop steps: worst difference {worst:.3g}, statuses {statuses}")
    assert worst <= TOL


def _run_open_loop_bm(natives, project_fmus, n_steps, params, seed=3):
    c = Raw(natives["BenchmarkECUNative"], "c", params)
    py = Raw(project_fmus["BenchmarkECU"], "py", params)
    outs = list(CONTROLLER_OUTPUTS)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for k in range(n_steps):
        u = list(rng.uniform([-100, -100, 20, -50, 300], [600, 600, 450, 2000, 3300]))
        if rng.random() < 0.05:
            u[int(rng.integers(5))] = [math.nan, math.inf, -math.inf, 1e300, -1e300, 25.0, 2500.0][int(rng.integers(7))]
        h = 0.08 if rng.random() > 0.02 else [0.0, -0.1, math.nan][int(rng.integers(3))]
        before = c.get(outs)
        c.set(CONTROLLER_INPUTS, u)
        py.set(CONTROLLER_INPUTS, u)
        sc, sp = c.step(0.08 * k, h), py.step(0.08 * k, h)
        assert sc == sp, (k, u, h, sc, sp)
        got, want = c.get(outs), py.get(outs)
        if sc != 0:
            assert got == before
        worst = max(worst, *(_diff(a, b) for a, b in zip(got, want, strict=True)))
        assert worst <= TOL, (k, u, got, want)
    c.close()
    py.close()
    return worst


@pytest.mark.parametrize("params", [{}, {"smoke_limiter_on": False}, {"rate_limits_on": False}])
def test_benchmark_random_steps_equal_the_python_bm(natives, project_fmus, params):
    """Random measurements (beyond the map axes, huge and non-finite ones, bad step sizes) with the
    limiters on and off: the same status and the same commands as BenchmarkECU.fmu."""
    assert _run_open_loop_bm(natives, project_fmus, 1000, params) <= TOL


SPEEDS = (1000.0, 1500.0, 2000.0, 2400.0)
CONTROLLERS = ("BenchmarkECU", "LinearMPC", "LpvMPC", "ImitationMPC")
#: The plants are equal bit for bit, so every loop through the native plant is the all-Python loop, bit
#: for bit, the LPV-MPC's too. (Before the Python plant computed its exp/log with vec_math's functions it
#: differed from the C in the last bits, and the LPV-MPC's SQP, whose stop at the first iterate inside its
#: KKT tolerance can flip with one ulp of torque_Nm, turned that into up to 7e-5 mg of fuel: its loops were
#: held to 2e-4 then.) The native BM against the Python BM is held to TOL.


def _loop(ctrl, plant, speed, cycles, seed=21):
    sc = closed_loop_scenario(str(ctrl), TRANSIENT_SPEED if speed == "transient" else speed, cycles, seed=seed,
                     plant=str(plant), plant_parameters={"noise_on": False})
    res = simulate(sc)
    assert res.ok, res.error
    return res.data


def _loop_diff(a, b) -> tuple[float, str]:
    cols = [c for c in a.columns if (c.startswith("plant.") or c.startswith("ctrl."))
            and not c.endswith(("solve_time_ms", "dostep_ms"))]  # wall-clock timings differ
    worst, where = 0.0, ""
    for col in cols:
        x, y = a[col].to_numpy(float), b[col].to_numpy(float)
        d = float(np.max(np.abs(x - y) / np.maximum(1.0, np.abs(y))))
        if d > worst:
            worst, where = d, col
    return worst, where


def _closed_loops(natives, project_fmus, cycles, speeds, controllers):
    worst = {}
    for speed in speeds:
        for ctrl in controllers:  # the native plant against the Python plant, each controller
            d, col = _loop_diff(_loop(project_fmus[ctrl], natives["EnginePlantNative"], speed, cycles),
                                _loop(project_fmus[ctrl], project_fmus["EnginePlant"], speed, cycles))
            worst[(ctrl, speed)] = (d, col)
        # the native BM against the Python BM (Python plant)
        d, col = _loop_diff(_loop(natives["BenchmarkECUNative"], project_fmus["EnginePlant"], speed, cycles),
                            _loop(project_fmus["BenchmarkECU"], project_fmus["EnginePlant"], speed, cycles))
        worst[("BenchmarkECUNative", speed)] = (d, col)
    return worst


def _bad(worst: dict) -> dict:
    """The loops that differ: the native plant's at all, the native BM's beyond TOL."""
    return {k: v for k, v in worst.items() if v[0] > (TOL if k[0] == "BenchmarkECUNative" else 0.0)}


def test_closed_loops_equal_the_python_twins(natives, project_fmus):
    """300-cycle closed loops at 1000/1500/2000/2400 rpm and on the transient speed scenario: the
    native plant in the loop of each controller gives every plant output and every command of the
    all-Python loop bit for bit; the native BM with the Python plant, within 1e-9."""
    worst = _closed_loops(natives, project_fmus, 300, (*SPEEDS, "transient"), CONTROLLERS)
    assert not _bad(worst), _bad(worst)


@pytest.mark.slow
def test_closed_loops_equal_the_python_twins_long(natives, project_fmus):
    """The 10 000-cycle loops: the native plant's bit for bit, the native BM's within 1e-9."""
    worst = _closed_loops(natives, project_fmus, 10_000, (*SPEEDS, "transient"), CONTROLLERS)
    for k, v in worst.items():
        print(f"10000-cycle loop {k}: worst difference {v[0]:.3g} ({v[1]})")
    assert not _bad(worst), _bad(worst)


def _noise_residuals(path, seed, n=2000):
    """p_man and torque of a noise-on run minus the noise-off run of the same FMU at fixed inputs."""
    runs = []
    for on in (True, False):
        p = Raw(path, "n", {"noise_on": on, "seed": seed})
        p.set(PLANT_INPUTS, [40.0, 2.0, 85.0, 1500.0])
        rows = []
        for k in range(n):
            assert p.step(0.08 * k, 0.08) == 0
            rows.append(p.get(["p_man_kPa", "torque_Nm"]))
        p.close()
        runs.append(np.array(rows))
    return runs[0] - runs[1]


def test_noise_on_matches_in_distribution(natives, project_fmus):
    """Noise on: the native plant draws its own normals (xoshiro256** + Box-Muller, not numpy's
    PCG64), so the runs are compared in distribution: the P_man residual (0.3 kPa sensor noise)
    and the torque residual (IMEP variation + 1 N*m) have the same mean (within 0.15 sigma), the
    same standard deviation (within 10 %) and no lag-1 autocorrelation (below 0.1) on both sides,
    over 2000 cycles; the native noise is reproducible from the seed and changes with it."""
    res = {"c": _noise_residuals(natives["EnginePlantNative"], 7),
           "py": _noise_residuals(project_fmus["EnginePlant"], 7)}
    for j, name in enumerate(("p_man_kPa", "torque_Nm")):
        a, b = res["c"][:, j], res["py"][:, j]
        assert abs(a.mean() - b.mean()) < 0.15 * b.std(), name
        assert abs(a.std() / b.std() - 1.0) < 0.10, (name, a.std(), b.std())
        for x in (a, b):
            assert abs(np.corrcoef(x[1:], x[:-1])[0, 1]) < 0.1, name
    assert abs(res["c"][:, 0].std() - 0.3) < 0.03  # the documented 0.3 kPa
    again = _noise_residuals(natives["EnginePlantNative"], 7, 50)
    assert np.array_equal(again, res["c"][:50])
    assert not np.array_equal(_noise_residuals(natives["EnginePlantNative"], 8, 50), again)


def test_plant_state_and_bad_parameters(natives, project_fmus):
    """FMU state get/set/serialise restores the plant exactly; parameters out of the Python core's
    bounds (ambient pressure, a negative seed) make initialisation fail with the reason logged and
    every doStep refused, as the Python FMU refuses them."""
    p = Raw(natives["EnginePlantNative"], "s")
    p.set(PLANT_INPUTS, [50.0, 0.0, 80.0, 1500.0])
    for k in range(20):
        assert p.step(0.08 * k, 0.08) == 0
    saved = p.f.getFMUState()
    blob = p.f.serializeFMUstate(saved)
    p.set(PLANT_INPUTS, [70.0, 5.0, 90.0, 1500.0])
    for k in range(5):
        p.step(0.08 * (20 + k), 0.08)
    want = p.get(list(PLANT_OUTPUTS))
    for state in (saved, p.f.deSerializeFMUstate(blob)):
        p.f.setFMUState(state)  # the inputs are part of the state: set them again
        p.set(PLANT_INPUTS, [70.0, 5.0, 90.0, 1500.0])
        for k in range(5):
            p.step(0.08 * (20 + k), 0.08)
        assert p.get(list(PLANT_OUTPUTS)) == want
    p.close()
    for params in ({"p_amb_kPa": 20.0}, {"T_amb_K": math.nan}, {"seed": -1}):
        for path in (natives["EnginePlantNative"], project_fmus["EnginePlant"]):
            md = read_model_description(str(path))
            f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
            f.instantiate(loggingOn=False)
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            vr = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
            (r, typ), = [vr[k] for k in params]
            {"Real": f.setReal, "Integer": f.setInteger}[typ]([r], list(params.values()))
            raw = f._functions
            raw["fmi2ExitInitializationMode"](f.component)  # native: fmi2Error; Python: logged, OK
            assert raw["fmi2DoStep"](f.component, 0.0, 0.08, 1) == 2, (path.name, params)
            f.freeInstance()

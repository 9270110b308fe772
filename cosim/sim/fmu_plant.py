"""The plant core's interface (``step``, ``outputs``) over a plant FMU in this process: the in-process
loop (:func:`cosim.sim.closed_loop.run_in_process`) drives EnginePlantNative.fmu, the C twin of the
Python plant, through FMI, bit for bit the numbers of ``fmus.engine.EngineModel`` at a tenth of its
cost per cycle (``tests/test_fmu_plant.py``; the twins' equality: ``tests/test_native_twins.py``).

The imitation pipeline's plants (data, DAgger, closed-loop checks: ``cosim.imitation.make_plant``)
are this one where a C compiler builds the FMU and the plant runs without noise (the C plant's noise
is its own generator's, equal to the Python plant's in distribution only); elsewhere the Python core.
"""

from __future__ import annotations

import ctypes
import functools
import os
import shutil
import tempfile
import weakref
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from fmu_common.signals import PLANT_INPUTS, cycle_time_s

NATIVE_PLANT = "EnginePlantNative"
#: ``IMPC_PYTHON_PLANT=1``: the in-process loops run the Python core (the same numbers, ten times the cost)
PYTHON_PLANT_ENV = "IMPC_PYTHON_PLANT"


@functools.cache
def _unpacked(fmu: str, stamp: float) -> tuple[str, Any]:
    """The FMU unzipped once per process (and file version), removed at exit."""
    del stamp
    where = extract(fmu, tempfile.mkdtemp(prefix="impc_plant_"))
    weakref.finalize(_unpacked, shutil.rmtree, where, True)
    return where, read_model_description(fmu)


@functools.cache
def native_plant_fmu() -> Path | None:
    """EnginePlantNative.fmu in the project's build folder, built when missing (None: no C compiler, no
    binary of this platform in it, or ``IMPC_PYTHON_PLANT`` set)."""
    import zipfile

    import fmpy

    if os.environ.get(PYTHON_PLANT_ENV):
        return None
    from ..fmubuild.build import build_any

    fmu = build_any(NATIVE_PLANT)
    if fmu is None:
        return None
    with zipfile.ZipFile(fmu) as z:
        has = f"binaries/{fmpy.platform}/{NATIVE_PLANT}{fmpy.sharedLibraryExtension}" in z.namelist()
    return fmu if has else None


class FmuPlant:
    """One instance of a plant FMU with the Python core's ``step``/``outputs``.

    ``parameters``: FMU parameter values by name (a population file's ``parameters``, ``noise_on``,
    ``seed``), checked as the core checks them (``ValueError`` naming the bound). A step the FMU
    refuses (a non-finite input, speed or step size not > 0) raises ``ValueError`` as the core does,
    the FMU's state untouched (fmi2Discard restores it).
    """

    def __init__(self, fmu: Path, parameters: dict[str, float] | None = None) -> None:
        where, md = _unpacked(str(fmu), Path(fmu).stat().st_mtime)
        self._vr = {v.name: v.valueReference for v in md.modelVariables}
        known = {v.name for v in md.modelVariables if v.causality == "parameter"}
        bad = sorted(set(parameters or {}) - known)
        if bad:
            raise ValueError(f"{Path(fmu).name} has no parameter {bad}; its parameters: {sorted(known)}")
        from .engines import engine_params

        engine_params({k: v for k, v in (parameters or {}).items() if k not in ("noise_on", "seed")})  # the reason
        self.parameters = dict(parameters or {})
        self._outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=where,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
        self._fmu.instantiate(loggingOn=False)
        weakref.finalize(self, FmuPlant._free, self._fmu)
        self._fmu.setupExperiment(startTime=0.0)
        self._fmu.enterInitializationMode()
        for k, v in (parameters or {}).items():
            if isinstance(v, bool):
                self._fmu.setBoolean([self._vr[k]], [v])
            elif k == "seed":
                self._fmu.setInteger([self._vr[k]], [int(v)])
            else:
                self._fmu.setReal([self._vr[k]], [float(v)])
        self._fmu.exitInitializationMode()
        vr_t = ctypes.c_uint * 4
        self._in_vr, self._in = vr_t(*(self._vr[k] for k in PLANT_INPUTS)), (ctypes.c_double * 4)()
        n = len(self._outputs)
        self._out_vr, self._out = (ctypes.c_uint * n)(*(self._vr[k] for k in self._outputs)), (ctypes.c_double * n)()
        self._t = 0.0

    @staticmethod
    def _free(fmu: FMU2Slave) -> None:
        try:
            fmu.terminate()
        finally:
            fmu.freeInstance()

    def outputs(self) -> dict[str, float]:
        """Current outputs without stepping."""
        f = self._fmu
        f.fmi2GetReal(f.component, self._out_vr, len(self._outputs), self._out)  # fmpy raises on an error
        return dict(zip(self._outputs, self._out, strict=True))

    def step(self, fuel_mg: float, soi_deg_atdc: float, vgt_pct_open: float, speed_rpm: float,
             dt_s: float | None = None) -> dict[str, float]:
        """Advance one engine cycle (or ``dt_s``) and return the outputs at its end."""
        f = self._fmu
        self._in[:] = (fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm)
        h = dt_s if dt_s is not None else (cycle_time_s(speed_rpm) if speed_rpm > 0 else speed_rpm)
        f.fmi2SetReal(f.component, self._in_vr, 4, self._in)
        try:
            f.fmi2DoStep(f.component, self._t, h, 1)
        except FMICallException as exc:
            raise ValueError(f"{NATIVE_PLANT} refused the step (fmi2 status {exc.status}): inputs "
                             f"{dict(zip(PLANT_INPUTS, self._in, strict=True))}, step {h!r} s") from exc
        self._t += h
        return self.outputs()


@functools.cache
def _steady_state_fn(fmu: str, stamp: float) -> tuple[Any, list[float], dict[str, int]]:
    """EnginePlantNative's ``impc_engine_steady_state`` (its binary in the unzipped FMU), the start values of
    every variable by value reference and the value references by name."""
    import fmpy

    where, md = _unpacked(fmu, stamp)
    name = md.coSimulation.modelIdentifier
    lib = ctypes.CDLL(str(Path(where) / "binaries" / fmpy.platform / f"{name}{fmpy.sharedLibraryExtension}"))
    fn = lib.impc_engine_steady_state
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = (dp, dp, dp, ctypes.c_double, ctypes.c_int, ctypes.c_double, dp, dp)
    fn.restype = ctypes.c_int
    n = max(v.valueReference for v in md.modelVariables) + 1
    start = [0.0] * n
    for v in md.modelVariables:
        if v.start is not None:
            start[v.valueReference] = float(v.start in (True, "true")) if v.type == "Boolean" else float(v.start)
    return fn, start, {v.name: v.valueReference for v in md.modelVariables}


def steady_state(fuel_mg: float, soi_deg_atdc: float, vgt_pct_open: float, speed_rpm: float,
                 params: Any = None, *, max_cycles: int = 600, tol_rel: float = 1e-7) -> Any:
    """``fmus.engine.steady_state`` (the same arguments) on the C plant: the same result bit for bit (the
    same guess, loop and tests; ``tests/test_fmu_plant.py``) at about a tenth of the cost, where a C
    compiler builds EnginePlantNative and the parameters are an engine the FMU's parameters describe
    (ambient and ``PlantVariation``); else the Python core's."""
    from dataclasses import asdict

    from fmus.engine import PLANT_OUTPUTS, EngineParams
    from fmus.engine import steady_state as py_steady_state
    from fmus.engine.model import RAD_S_PER_KRPM, steady_state_result, steady_state_start

    from .engines import engine_params

    p = params if params is not None else EngineParams()
    parameters = {"p_amb_kPa": p.p_amb_kPa, "T_amb_K": p.T_amb_K, **asdict(p.variation)}
    fmu = native_plant_fmu()
    if fmu is None or max_cycles < 1 or engine_params(parameters) != p:
        return py_steady_state(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm, params, max_cycles=max_cycles,
                               tol_rel=tol_rel)
    p, g, dt_long = steady_state_start(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm, p)
    fn, start, vr = _steady_state_fn(str(fmu), fmu.stat().st_mtime)
    vals = list(start)
    for k, v in parameters.items():
        vals[vr[k]] = float(v)
    d4 = ctypes.c_double * 4
    out, info = (ctypes.c_double * len(PLANT_OUTPUTS))(), (ctypes.c_double * 3)()
    x0 = d4(g.p_man_kPa * 1e3, g.p_exh_kPa * 1e3, g.turbo_speed_krpm * RAD_S_PER_KRPM, g.vgt_pos_pct_open / 100.0)
    if fn((ctypes.c_double * len(vals))(*vals), x0, d4(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm), dt_long,
          max_cycles, tol_rel, out, info):
        raise FloatingPointError(f"{NATIVE_PLANT}: a steady-state step produced a non-finite output")
    return steady_state_result(p, dict(zip(PLANT_OUTPUTS, out, strict=True)), bool(info[0]), int(info[1]), info[2])

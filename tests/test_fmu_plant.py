"""The in-process plant over EnginePlantNative.fmu (``cosim.sim.fmu_plant.FmuPlant``): the Python core's
numbers bit for bit, step by step and in the imitation pipeline's closed loops, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.sim.closed_loop import run_in_process
from cosim.sim.engines import engine_params, load_population
from cosim.sim.fmu_plant import FmuPlant, native_plant_fmu
from fmus.engine import EngineModel


@pytest.fixture(scope="module")
def plant_fmu(native_fmus):
    return native_fmus["EnginePlantNative"]


@pytest.mark.parametrize("engine", [None, 5, 41])
def test_random_steps_give_the_python_cores_outputs_bit_for_bit(plant_fmu, engine):
    """Random commands over the whole input box (saturated ones included), speed changes and steps of
    other lengths than one cycle (as steady states take them), on the nominal engine and two drawn
    ones: every output of every step equal, and the same output names."""
    params = load_population()[engine]["parameters"] if engine is not None else {}
    py, c = EngineModel(engine_params(params) if params else None), FmuPlant(plant_fmu, params)
    assert c.outputs() == py.outputs()
    rng = np.random.default_rng(engine or 0)
    for k in range(600):
        u = (rng.uniform(-5, 130), rng.uniform(-35, 25), rng.uniform(-5, 105),
             1500.0 if k < 200 else rng.uniform(900, 2600))
        dt = 6 * 120.0 / u[3] if k % 50 == 7 else None
        assert c.step(*u, dt_s=dt) == py.step(*u, dt_s=dt), k


def test_a_refused_step_raises_and_changes_nothing(plant_fmu):
    py, c = EngineModel(), FmuPlant(plant_fmu)
    for bad in ((np.nan, 0.0, 50.0, 1500.0), (40.0, 0.0, 50.0, 0.0), (40.0, np.inf, 50.0, 1500.0)):
        with pytest.raises(ValueError, match="refused the step"):
            c.step(*bad)
    with pytest.raises(ValueError, match="step"):
        c.step(40.0, 0.0, 50.0, 1500.0, dt_s=-1.0)
    assert c.step(40.0, -3.0, 60.0, 1500.0) == py.step(40.0, -3.0, 60.0, 1500.0)
    with pytest.raises(ValueError, match="no parameter"):
        FmuPlant(plant_fmu, {"friction_factr": 1.0})
    with pytest.raises(ValueError, match="p_amb_kPa"):
        FmuPlant(plant_fmu, {"p_amb_kPa": 5.0})


def test_the_lpv_mpc_closed_loop_on_an_engine_is_the_same_run(plant_fmu):
    """The imitation data's loop (the LPV-MPC expert, a drawn engine, 250 cycles): every feature, label,
    output and solver status equal on the C plant and on the Python core."""
    from cosim.imitation.config import DataConfig
    from cosim.imitation.dataset import torque_reference
    from cosim.imitation.experts import make_expert

    params = load_population()[12]["parameters"]
    ref = torque_reference(250, 3, DataConfig(), 1300.0)
    runs = [run_in_process(plant, make_expert("lpv-mpc"), ref, 1300.0)
            for plant in (FmuPlant(plant_fmu, params), EngineModel(engine_params(params)))]
    for k in ("features", "label", "applied", "outputs", "status"):
        assert np.array_equal(runs[0][k], runs[1][k]), k


def test_make_plant_takes_the_c_plant_without_noise_and_the_python_core_otherwise(plant_fmu, monkeypatch):
    from cosim.imitation.experts import make_plant

    native_plant_fmu.cache_clear()
    try:
        assert isinstance(make_plant(0), FmuPlant) and make_plant(0, False, {"p_amb_kPa": 95.0}).parameters == {
            "p_amb_kPa": 95.0}
        assert isinstance(make_plant(0, True), EngineModel)  # the C plant's noise is its own generator's
        with pytest.raises(ValueError):
            make_plant(0, False, {"friction_factor": -1.0})  # checked by the core's parameters, as before
        import fmpy

        with monkeypatch.context() as m:  # a platform the FMU has no binary for (macOS: built from sources)
            m.setattr(fmpy, "platform", "darwin64")
            native_plant_fmu.cache_clear()
            assert native_plant_fmu() is None and isinstance(make_plant(0), EngineModel)
        monkeypatch.setenv("IMPC_PYTHON_PLANT", "1")
        native_plant_fmu.cache_clear()
        assert isinstance(make_plant(0), EngineModel)
    finally:
        native_plant_fmu.cache_clear()


def test_the_c_steady_state_is_the_python_cores_bit_for_bit(plant_fmu):
    """``cosim.sim.fmu_plant.steady_state`` against ``fmus.engine.steady_state`` over the whole input box
    and beyond it (saturated), on the nominal engine and drawn ones, both tolerances the studies use and a
    ``max_cycles`` too short to settle: every output (in the same order), converged, cycles and change."""
    import warnings

    from cosim.sim.fmu_plant import steady_state as c_steady_state
    from fmus.engine import steady_state

    pop = load_population()
    rng = np.random.default_rng(1)
    unsettled = 0
    for i in range(40):
        u = (rng.uniform(-2, 125), rng.uniform(-32, 22), rng.uniform(-2, 102), rng.uniform(700, 2800))
        params = engine_params(pop[i]["parameters"]) if i % 3 == 0 else None
        kw = {"tol_rel": 1e-6 if i % 2 else 1e-7, "max_cycles": 600 if i % 5 else 3}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            py, c = steady_state(*u, params, **kw), c_steady_state(*u, params, **kw)
        assert list(c.items()) == list(py.items()), (i, u)
        assert (c.converged, c.cycles) == (py.converged, py.cycles) and c.change_rel == py.change_rel, (i, u)
        assert len(caught) == 2 * (not py.converged)  # each warns where it did not settle
        unsettled += not py.converged
    assert unsettled >= 4  # the short max_cycles did stop some

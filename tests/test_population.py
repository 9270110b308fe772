"""The population of engines (cosim.studies.population): the shipped file is what its seeded draw gives,
every engine lies in the plant's accepted ranges, bad inputs are one-line errors, the figures are
against the BM on the same engine, and the runs give the same numbers in processes and on a Dask
LocalCluster, bit for bit (only the wall-clock columns differ)."""

from __future__ import annotations

import json
import math
from dataclasses import fields

import numpy as np
import pandas as pd
import pytest

from cosim.sim.metrics import relative_to_benchmark
from cosim.sim.scenario import InputError
from cosim.studies import population as pop
from fmus.engine import EngineParams, PlantVariation

TIMING = ("ctrl_step_ms", "plant_step_ms", "ctrl_solve_ms")


def test_the_shipped_population_is_what_its_seeded_draw_gives():
    doc = json.loads(pop.POPULATION_FILE.read_text())
    prov = doc["provenance"]
    assert (prov["seed"], prov["size"]) == (pop.POPULATION_SEED, pop.POPULATION_SIZE)
    assert prov["command"].startswith("python -m cosim population --draw")
    drawn = json.loads(json.dumps(pop.draw_population(prov["size"], prov["seed"])))
    assert doc["engines"] == drawn
    assert doc["distributions"] == {k: {"draw": d.text(), "what": d.what} for k, d in pop.DISTRIBUTIONS.items()}
    assert pop.draw_population(8, 1) != pop.draw_population(8, 2)


def test_every_engine_is_inside_the_plant_ranges_and_spans_the_stated_conditions():
    engines = pop.load_population()
    ranges = {f.name: (f.metadata["lo"], f.metadata["hi"]) for f in (*fields(PlantVariation), *fields(EngineParams))
              if "lo" in f.metadata}
    for e in engines:
        for k, v in e["parameters"].items():
            lo, hi = ranges[k]
            assert lo <= v <= hi, (e["engine"], k, v)
    alt = np.array([e["conditions"]["altitude_m"] for e in engines])
    temp = np.array([e["parameters"]["T_amb_K"] for e in engines]) - 273.15
    assert alt.min() < 300 and alt.max() > 2200 and temp.min() < -12 and temp.max() > 32
    p = np.array([e["parameters"]["p_amb_kPa"] for e in engines])
    assert p.max() <= 101.325 and p.min() > 74.0  # ISA, sea level to 2500 m
    assert math.isclose(pop.isa_pressure_kPa(2500.0), 74.68, abs_tol=0.01)
    # a low-cetane fuel ignites later: the plant's own delay ratio
    assert pop.delay_factor_of_cetane(40.0) > 1.0 > pop.delay_factor_of_cetane(60.0)


def test_bad_inputs_are_one_line_errors(tmp_path):
    bad = tmp_path / "pop.json"
    bad.write_text(json.dumps({"engines": [{"engine": 0, "parameters": {"p_amb_kPa": 100.0, "T_amb_K": 290.0,
                                                                         "friction_factor": 3.0}}]}))
    with pytest.raises(InputError, match="friction_factor = 3.0"):
        pop.load_population(bad)
    bad.write_text("not json")
    with pytest.raises(InputError, match="a population file"):
        pop.load_population(bad)
    with pytest.raises(InputError, match="--controllers"):
        pop.run_population(pop.load_population()[:1], ["NoSuchController"])
    with pytest.raises(InputError, match="--engines"):
        pop.main(["--engines", "0"])


def _numbers(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in df if c.startswith(TIMING)]).reset_index(drop=True)


def test_processes_and_dask_give_the_same_numbers_against_the_bm_on_the_same_engine(native_fmus, project_fmus):
    from dask.distributed import Client, LocalCluster

    engines = pop.load_population()[:2]
    fmu_dir = native_fmus["EnginePlantNative"].parent
    kw = dict(labels=["BM", "LPV-MPC"], cycles=80, transient_cycles=60, progress=False, fmu_dir=fmu_dir)
    a = pop.run_population(engines, executor="processes", **kw)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            Client(cl) as client:
        b = pop.run_population(engines, executor="dask", address=client, **kw)
    assert _numbers(a).equals(_numbers(b))
    assert len(a) == (2 + 1) * 3 * 2 and (a["error"] == "").all()  # the nominal engine runs too
    for (_, _), g in a.groupby(["engine", "scenario"]):
        bm, lpv = g[g.controller == "BM"].iloc[0], g[g.controller == "LPV-MPC"].iloc[0]
        assert bm.NOx_pct == bm.FQ_pct == bm.load_error_pp == 0.0
        rel = relative_to_benchmark(lpv.to_dict(), bm.to_dict())
        assert (lpv.NOx_pct, lpv.FQ_pct, lpv.load_error_pp) == (rel["nox_pct"], rel["fq_pct"], rel["load_error_pct"])
    # three engines are three engines: the BM's own figures differ between them
    bms = a[(a.controller == "BM") & (a.scenario == "1500rpm")]
    assert bms.cum_nox_ppm_s.nunique() == 3
    table = pop.summary_table(a)
    assert set(table.controller) == {"BM", "LPV-MPC"} and (table.engines == 2).all()
    assert "LPV-MPC" in pop.answer(table)


def test_the_python_fmus_give_the_native_numbers_for_the_bm(native_fmus, project_fmus):
    """--python runs the Python twins: the plant and the BM agree with the C ones to rounding."""
    engines = pop.load_population()[3:4]
    fmu_dir = native_fmus["EnginePlantNative"].parent
    kw = dict(labels=["BM"], cycles=100, transient_cycles=0, progress=False, fmu_dir=fmu_dir, executor="inprocess")
    c, py = pop.run_population(engines, **kw), pop.run_population(engines, python=True, **kw)
    for col in ("cum_nox_ppm_s", "cum_fuel_mg", "load_error_pct"):
        assert np.allclose(c[col], py[col], rtol=1e-9, atol=0), col


def test_training_data_on_engines_covers_every_engine_and_the_nominal_plan_is_unchanged(monkeypatch):
    from cosim.imitation.config import DataConfig
    from cosim.imitation.experts import make_plant
    from cosim.sim.fmu_plant import native_plant_fmu

    nominal = DataConfig()
    assert nominal.runs() == [(s, {}) for s in nominal.speeds_rpm]  # as before: one run per speed
    engines = pop.load_population()[:10]
    cfg = DataConfig(engines=tuple(tuple(sorted(e["parameters"].items())) for e in engines))
    plan = cfg.runs()
    assert len(plan) == 10 and [p for _, p in plan] == [e["parameters"] for e in engines]
    assert {s for s, _ in plan} == set(cfg.speeds_rpm)
    monkeypatch.setenv("IMPC_PYTHON_PLANT", "1")  # the Python core (the C plant's parameters: test_fmu_plant)
    native_plant_fmu.cache_clear()
    plant = make_plant(3, False, engines[0]["parameters"])
    assert plant.params.variation.friction_factor == engines[0]["parameters"]["friction_factor"]
    assert plant.params.p_amb_kPa == engines[0]["parameters"]["p_amb_kPa"]
    assert make_plant(3).params == EngineParams()
    native_plant_fmu.cache_clear()


@pytest.mark.parametrize("argv", [["--population-engines", "0"], ["--population-engines", "65"]])
def test_train_imitation_refuses_a_bad_population_option_in_one_line(argv, tmp_path):
    from cosim.imitation.cli import main

    with pytest.raises(InputError, match="--population-engines") as exc:
        main([*argv, "--out", str(tmp_path), "--weights", str(tmp_path / "w.safetensors"), "--quick"])
    assert "\n" not in str(exc.value)


def test_the_drivers_table_finds_a_planted_dependence():
    engines = pop.load_population()[:20]
    rows = [{"engine": e["engine"], "scenario": "1500rpm", "controller": "X", "error": "",
             "load_error_pct": 3.0 * e["parameters"]["friction_factor"], "cum_nox_ppm_s": -e["parameters"]["T_amb_K"],
             "nox_violations": 0} for e in engines]
    why = pop.drivers(pd.DataFrame(rows), engines).set_index("figure")["largest rank correlations"]
    assert why["load_error_pct"].startswith("friction_factor +1.00")
    assert why["cum_nox_ppm_s"].startswith("T_amb_K -1.00")
    assert why["nox_violations"] == "-"

"""``python -m cosim population``: every controller on a population of engines, against the
benchmark on the same engine.

The paper's claim is that an online-optimised controller beats the calibration-based production
controller. On the nominal plant it is compared on, the benchmark ECU sits on that plant's
NOx-fuel front (docs/tradeoff.md). A production calibration, though, is made once, on a nominal
engine, and then runs on every engine of the production spread, at every altitude and ambient
temperature, with parts that age. This study runs every controller, its nominal models, maps
and network untouched, on a seeded population of such engines (``fmus.engine.PlantVariation``
and the ambient parameters; docs/plant-variation.md), on the comparison's unseen references at
1500 and 1200 rpm and its transient scenario, and scores each against the BM on the same engine.

The population is a data file (:data:`POPULATION_FILE`, written by ``--draw`` with its
provenance), so every controller and every rerun meets the same engines. The runs go through the
executor (processes by default, Dask with ``--executor dask``), on the native FMUs by default
(``--python``: the Python FMUs). Each task returns its run's summary only, not its data.

Nothing is tuned per engine: the BM keeps the nominal calibration, the MPCs their nominal
models and weights, the networks their weights. The metrics score the plant's true torque and
NOx (the controllers read the sensors).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fmu_common.signals import CONSTRAINTS
from fmu_common.vec_math import power_s
from fmus.engine import EngineParams, PlantVariation
from fmus.engine.combustion import ignition_delay_deg

from ..common.provenance import git_commit, provenance_command, repo_relative
from ..fmubuild.build import REPO, ensure_built
from ..sim.engines import POPULATION_FILE, load_population
from ..sim.executor import make_executor, map_tasks
from ..sim.metrics import FQ_MAX_MG, relative_to_benchmark, scored_column, summary
from ..sim.scenario import bad_value
from .experiments import N_CYCLES, TRANSIENT, TRANSIENT_CYCLES, UNSEEN_SEED, Case, compare_scenario, markdown_table

POPULATION_SEED = 2026  #: the seed of the shipped population
POPULATION_SIZE = 64  #: engines in the shipped population

#: label -> (native FMU, Python FMU, controller parameters). The full-range imitation has no C
#: FMU of its own (ImitationMPCNative carries the 1500 rpm network only): it runs on the Python FMU.
CONTROLLERS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "BM": ("BenchmarkECUNative", "BenchmarkECU", {}),
    "LMPC": ("LinearMPCNative", "LinearMPC", {}),
    "LPV-MPC": ("LpvMPCNative", "LpvMPC", {}),
    "Imitative LPV-MPC": ("ImitationMPCNative", "ImitationMPC", {}),
    "LPV-MPC (full range)": ("LpvMPCNative", "LpvMPC", {"model": "svm_lpv_full_range"}),
    "Imitative LPV-MPC (full range)": ("ImitationMPC", "ImitationMPC", {"network": "imitation_lstm_full_range"}),
}
CASES: tuple[Case, ...] = (Case.constant(1500.0), Case.constant(1200.0), TRANSIENT)
#: the label of an extra imitation network (``--network``), run beside the shipped ones
EXTRA_NETWORK = "Imitative LPV-MPC (--network)"
#: each imitation network and the LPV-MPC it was trained on (the accuracy measure of the imitation page)
IMITATIONS: dict[str, str] = {"Imitative LPV-MPC": "LPV-MPC", "Imitative LPV-MPC (full range)": "LPV-MPC (full range)",
                              EXTRA_NETWORK: "LPV-MPC"}
COMMANDS: tuple[str, ...] = ("fuel_mg", "soi_deg_atdc", "vgt_pct_open")
#: the nominal engine, run beside the population as its reference (engine -1: default parameters)
NOMINAL_ENGINE: dict[str, Any] = {"engine": -1, "conditions": {}, "parameters": {}}

# ------------------------------------------------------------------------------------------ the population
#: ISA (ISO 2533) troposphere: p = P0 (1 - L h / T0)^(g M / (R L))
_ISA_P0_KPA, _ISA_K, _ISA_EXP = 101.325, 2.25577e-5, 5.25588
#: the state at injection at which a cetane number is turned into an ignition-delay factor
_ID_STATE = (60.0, 850.0, 6.9)  # p [bar], T [K], mean piston speed [m/s]


def isa_pressure_kPa(altitude_m: float) -> float:
    """Ambient pressure of the International Standard Atmosphere at ``altitude_m``."""
    return _ISA_P0_KPA * power_s(1.0 - _ISA_K * altitude_m, _ISA_EXP)  # vec_math: the same bits on every platform


def delay_factor_of_cetane(cetane: float) -> float:
    """The plant's own ignition-delay ratio (Hardenberg-Hase, docs/plant.md) of a fuel of this
    cetane number against the calibration fuel, at a typical state at injection."""
    nominal = EngineParams().combustion.cetane
    return ignition_delay_deg(*_ID_STATE, cetane) / ignition_delay_deg(*_ID_STATE, nominal)


@dataclass(frozen=True)
class Draw:
    """One stated distribution: ``kind`` normal (a, b = mean, sigma) or uniform (a, b = low, high)."""

    kind: str
    a: float
    b: float
    what: str

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.normal(self.a, self.b, n) if self.kind == "normal" else rng.uniform(self.a, self.b, n)

    def text(self) -> str:
        return f"N({self.a:g}, {self.b:g})" if self.kind == "normal" else f"U({self.a:g}, {self.b:g})"


#: The distributions, drawn in this order (one vector each, from one PCG64 generator). "age" is the
#: engine's life fraction; each ageing drift is age x its draw.
DISTRIBUTIONS: dict[str, Draw] = {
    "altitude_m": Draw("uniform", 0.0, 2500.0, "site altitude, sea level to 2500 m (ambient pressure by ISA)"),
    "T_amb_C": Draw("uniform", -20.0, 40.0, "ambient temperature"),
    "cetane": Draw("uniform", 40.0, 60.0, "fuel cetane number (ASTM D975 minimum to premium)"),
    "age": Draw("uniform", 0.0, 1.0, "life fraction: new to end of life"),
    "injector_production": Draw("normal", 1.0, 0.02, "injector delivery, production spread"),
    "injector_ageing": Draw("uniform", -0.06, 0.03, "injector delivery drift at end of life (coking, wear)"),
    "soi_production_deg": Draw("normal", 0.0, 0.5, "injection timing error, production spread"),
    "soi_ageing_deg": Draw("uniform", -1.0, 1.0, "injection timing drift at end of life"),
    "turbo_production": Draw("normal", 1.0, 0.015, "turbocharger efficiency, production spread"),
    "turbo_ageing": Draw("uniform", 0.0, 0.10, "turbocharger efficiency loss at end of life (fouling, wear)"),
    "friction_production": Draw("normal", 1.0, 0.05, "friction, production spread and oil"),
    "torque_sensor_gain": Draw("normal", 1.0, 0.02, "torque estimate gain"),
    "torque_sensor_offset_Nm": Draw("normal", 0.0, 5.0, "torque estimate offset"),
    "p_man_sensor_gain": Draw("normal", 1.0, 0.01, "MAP sensor gain"),
    "p_man_sensor_offset_kPa": Draw("normal", 0.0, 1.0, "MAP sensor offset"),
    "nox_sensor_gain": Draw("normal", 1.0, 0.05, "NOx sensor gain, production"),
    "nox_sensor_ageing": Draw("uniform", -0.10, 0.0, "NOx sensor gain loss at end of life"),
    "nox_sensor_offset_ppm": Draw("normal", 0.0, 5.0, "NOx sensor offset"),
}


def _clip(name: str, value: float) -> float:
    """``value`` inside the plant's accepted range of parameter ``name`` (a draw beyond it is rare)."""
    if name in ("p_amb_kPa", "T_amb_K"):
        md = {f.name: f.metadata for f in fields(EngineParams)}[name]
    else:
        md = {f.name: f.metadata for f in fields(PlantVariation)}[name]
    return float(min(max(value, md["lo"]), md["hi"]))


def draw_population(n: int = POPULATION_SIZE, seed: int = POPULATION_SEED) -> list[dict[str, Any]]:
    """``n`` engines from :data:`DISTRIBUTIONS` (seeded): each the drawn conditions and the plant
    parameters they give (every value inside the plant's accepted range)."""
    if n < 1:
        raise bad_value("population", "--size", n, "allowed: an integer >= 1")
    rng = np.random.Generator(np.random.PCG64(seed))
    d = {name: dist.sample(rng, n) for name, dist in DISTRIBUTIONS.items()}
    engines = []
    for k in range(n):
        x = {name: float(v[k]) for name, v in d.items()}
        age = x["age"]
        params = {
            "p_amb_kPa": isa_pressure_kPa(x["altitude_m"]),
            "T_amb_K": x["T_amb_C"] + 273.15,
            "injector_delivery_factor": x["injector_production"] * (1.0 + age * x["injector_ageing"]),
            "soi_offset_deg": x["soi_production_deg"] + age * x["soi_ageing_deg"],
            "turbo_efficiency_factor": x["turbo_production"] * (1.0 - age * x["turbo_ageing"]),
            "friction_factor": x["friction_production"],
            "ignition_delay_factor": delay_factor_of_cetane(x["cetane"]),
            "torque_sensor_gain": x["torque_sensor_gain"],
            "torque_sensor_offset_Nm": x["torque_sensor_offset_Nm"],
            "p_man_sensor_gain": x["p_man_sensor_gain"],
            "p_man_sensor_offset_kPa": x["p_man_sensor_offset_kPa"],
            "nox_sensor_gain": x["nox_sensor_gain"] * (1.0 + age * x["nox_sensor_ageing"]),
            "nox_sensor_offset_ppm": x["nox_sensor_offset_ppm"],
        }
        engines.append({"engine": k, "conditions": {n_: x[n_] for n_ in ("altitude_m", "T_amb_C", "cetane", "age")},
                        "parameters": {name: _clip(name, v) for name, v in params.items()}})
    return engines


def write_population(path: Path, n: int, seed: int, argv: list[str]) -> dict[str, Any]:
    """Draw the population and write it with its provenance (JSON)."""
    doc = {"provenance": {"command": provenance_command("python -m cosim population", argv), "seed": seed,
                          "size": n, "code_version": git_commit()},
           "distributions": {name: {"draw": dist.text(), "what": dist.what} for name, dist in DISTRIBUTIONS.items()},
           "engines": draw_population(n, seed)}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


# ------------------------------------------------------------------------------------------ the runs
@dataclass(frozen=True)
class Job:
    """One closed loop: an engine, a scenario, a controller (picklable: it goes to a worker)."""

    engine: int
    case: Case
    label: str
    scenario: Any


def run_job(job: Job) -> dict[str, Any]:
    """Top-level task: run one job through the master and return its row (summary, no data)."""
    from ..sim.master import simulate

    res = simulate(job.scenario)
    row: dict[str, Any] = {"engine": job.engine, "scenario": job.case.name, "controller": job.label,
                           "error": res.error or ""}
    d = res.data
    if d is not None and len(d):
        row |= summary(d)
        row["short_at_fq_max_cycles"] = short_at_full_fuel(d)
        if job.label in IMITATIONS or job.label in IMITATIONS.values():  # the moves, for the imitation's accuracy
            row["applied"] = np.column_stack([d[f"ctrl.{c}"].to_numpy() for c in COMMANDS])
    return row


def short_at_full_fuel(df: pd.DataFrame, plant: str = "plant", ctrl: str = "ctrl") -> int:
    """Cycles with FQ at its upper limit (within 0.01 mg) and the true torque more than 1 N*m short of
    the reference: the engine cannot give what is asked (a worn turbocharger at altitude, say)."""
    col = f"{ctrl}.fuel_mg"
    tq = scored_column(df, plant, "torque_Nm")
    if col not in df or tq not in df or "ref.torque_ref_Nm" not in df:
        return 0
    short = (df[col].to_numpy() >= FQ_MAX_MG - 0.01) & (df[tq].to_numpy() < df["ref.torque_ref_Nm"].to_numpy() - 1.0)
    return int(short.sum())


def jobs_for(engines: list[dict[str, Any]], labels: list[str], paths: dict[str, str], plant: str, python: bool,
             cycles: int, transient_cycles: int, seed: int = UNSEEN_SEED) -> list[Job]:
    """Every engine x scenario x controller, in that order."""
    jobs = []
    for e in engines:
        for case in CASES:
            n = transient_cycles if case is TRANSIENT else cycles
            if n <= 0:
                continue
            for label in labels:
                native, py, params = CONTROLLERS[label]
                sc = compare_scenario(label, paths[py if python else native], case, n, seed, paths[plant], params,
                                      dict(e["parameters"]))
                jobs.append(Job(int(e["engine"]), case, label, sc))
    return jobs


def network_fmus(weights: Path, dest: Path, artifacts: Path | None = None) -> dict[str, str]:
    """ImitationMPCNative.fmu and ImitationMPC.fmu carrying the network ``weights`` (a safetensors file
    as ``train-imitation`` writes it, its JSON sidecar beside it) in place of the 1500 rpm one, built
    into ``dest`` from a copy of ``artifacts`` (default: the shipped ones)."""
    import shutil

    weights = Path(weights)
    sidecar = weights.with_suffix(".json")
    if not weights.exists() or not sidecar.exists():
        raise bad_value("population", "--network", repo_relative(weights, True),
                        "a network as train-imitation writes it (.safetensors with its .json beside it)")
    art = dest / "artifacts"
    if art.exists():
        shutil.rmtree(art)
    shutil.copytree(artifacts or REPO / "controllers_fmu" / "artifacts", art)
    shutil.copyfile(weights, art / "imitation_lstm.safetensors")
    shutil.copyfile(sidecar, art / "imitation_lstm.json")
    built = ensure_built(["ImitationMPCNative", "ImitationMPC"], dest / "fmus", force=True, artifact_dir=art)
    return {name: str(path) for name, path in built.items()}


def run_population(engines: list[dict[str, Any]], labels: list[str] | None = None, python: bool = False,
                   cycles: int = N_CYCLES, transient_cycles: int = TRANSIENT_CYCLES, executor: str = "processes",
                   address: str | Any | None = None, progress: bool = True,
                   fmu_dir: Path | None = None, nominal: bool = True,
                   network: dict[str, str] | None = None) -> pd.DataFrame:
    """Run every job and return one row per engine x scenario x controller, with the figures
    against the BM on the same engine and scenario (``NOx_pct``, ``FQ_pct``, ``load_error_pp``).
    ``nominal``: the nominal engine (engine -1) runs too, as the population's reference. Rows of an
    imitation network and of its LPV-MPC carry their moves (``applied``, cycles x FQ/SOI/VGT).
    ``network`` (:func:`network_fmus`): an extra network, run as :data:`EXTRA_NETWORK`."""
    labels = list(labels or CONTROLLERS)
    for w in labels:
        if w not in CONTROLLERS:
            raise bad_value("population", "--controllers", w, f"allowed: {', '.join(CONTROLLERS)}")
    if "BM" not in labels:
        labels = ["BM", *labels]
    plant = "EnginePlant" if python else "EnginePlantNative"
    names = sorted({plant} | {CONTROLLERS[k][1 if python else 0] for k in labels})
    if fmu_dir is None:
        paths = {k: str(v) for k, v in ensure_built(names).items()}
    else:
        paths = {n: str(Path(fmu_dir) / f"{n}.fmu") for n in names}
        missing = [n for n in names if not Path(paths[n]).exists()]
        if missing:
            raise bad_value("population", "--fmu-dir", str(fmu_dir), f"it lacks {', '.join(missing)}")
    everyone = ([NOMINAL_ENGINE] if nominal else []) + list(engines)
    jobs = jobs_for(everyone, labels, paths, plant, python, cycles, transient_cycles)
    if network:
        extra = paths | {n: network[n] for n in ("ImitationMPCNative", "ImitationMPC")}
        jobs += [replace(j, label=EXTRA_NETWORK) for j in
                 jobs_for(everyone, ["Imitative LPV-MPC"], extra, plant, python, cycles, transient_cycles)]
    with make_executor(executor, address, max_workers=min(len(jobs), os.cpu_count() or 1)) as ex:
        rows = map_tasks(ex, run_job, jobs, progress, "closed loops")
    return against_benchmark(pd.DataFrame(rows))


def against_benchmark(df: pd.DataFrame) -> pd.DataFrame:
    """Each row's NOx, fuel and load error against the BM's row of the same engine and scenario."""
    out = []
    for (_, _), g in df.groupby(["engine", "scenario"], sort=False):
        bm = g[g.controller == "BM"]
        b = bm.iloc[0].to_dict() if len(bm) and not bm.iloc[0]["error"] else None
        for _, r in g.iterrows():
            row = r.to_dict()
            ok = b is not None and not row["error"]
            rel = relative_to_benchmark(row, b) if ok else {}
            row["NOx_pct"] = rel.get("nox_pct", math.nan)
            row["FQ_pct"] = rel.get("fq_pct", math.nan)
            row["load_error_pp"] = rel.get("load_error_pct", math.nan)
            out.append(row)
    return pd.DataFrame(out)


def imitation_shift(df: pd.DataFrame) -> pd.DataFrame:
    """Per engine, scenario and imitation network: how far its moves stray from those of the
    LPV-MPC it imitates on the same engine (each in its own closed loop on the same reference: the
    imitation page's closed-loop comparison), as the RMSE of FQ, SOI and VGT over the command's range
    in the paper's constraint table, in %; and what that costs against the LPV-MPC (NOx %, fuel %,
    load error pp). The imitation page's NRMSE divides by the expert's own range over the run; on
    a run where the LPV-MPC holds SOI at a bound that range is 0, so this one divides by the box."""
    rows = []
    span = np.array([CONSTRAINTS[c][1] - CONSTRAINTS[c][0] for c in COMMANDS])
    ok = df[df["error"] == ""]
    for (engine, scenario), g in ok.groupby(["engine", "scenario"], sort=False):
        by = {r.controller: r for r in g.itertuples(index=False)}
        for net, expert in IMITATIONS.items():
            if net not in by or expert not in by:
                continue
            n, e = by[net], by[expert]
            u = 100.0 * np.sqrt(np.mean((np.asarray(n.applied) - np.asarray(e.applied)) ** 2, axis=0)) / span
            rel = relative_to_benchmark(n._asdict(), e._asdict())
            rows.append({"engine": engine, "scenario": scenario, "network": net,
                         **{f"{c}_rmse_pct_of_box": float(v) for c, v in zip(COMMANDS, u, strict=True)},
                         "NOx_vs_expert_pct": rel["nox_pct"], "FQ_vs_expert_pct": rel["fq_pct"],
                         "load_error_vs_expert_pp": rel["load_error_pct"]})
    return pd.DataFrame(rows)


def shift_table(shift: pd.DataFrame) -> pd.DataFrame:
    """Per scenario and network: the nominal engine's value of each measure beside the population's
    median, p90 and worst (the largest; for the cost, the largest in absolute value)."""
    rows = []
    cols = [*(f"{c}_rmse_pct_of_box" for c in COMMANDS), "NOx_vs_expert_pct", "FQ_vs_expert_pct",
            "load_error_vs_expert_pp"]
    for (scenario, net), g in shift.groupby(["scenario", "network"], sort=False):
        nom, popn = g[g.engine == -1], g[g.engine != -1]
        for col in cols:
            x = popn[col].to_numpy(dtype=float)
            worst = float(x[np.argmax(np.abs(x))]) if len(x) else math.nan
            rows.append({"scenario": scenario, "network": net, "measure": col,
                         "nominal": float(nom[col].iloc[0]) if len(nom) else math.nan,
                         "median": float(np.median(x)) if len(x) else math.nan,
                         "p90": float(np.percentile(x, 90)) if len(x) else math.nan, "worst": worst})
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------ summaries
def summary_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per scenario and controller: median, p10, p90 and worst of the figures against the BM; the
    engines on which it beats the BM on NOx and fuel at once without tracking worse (by more than
    0.1 pp); NOx-limit violations, cycles short at full fuel and fallbacks, summed over engines."""
    rows = []
    for (scenario, label), g in df.groupby(["scenario", "controller"], sort=False):
        nom = g[(g.engine == -1) & (g["error"] == "")]
        g = g[g.engine != -1]
        ok = g[g["error"] == ""]
        row: dict[str, Any] = {"scenario": scenario, "controller": label, "engines": int(len(ok)),
                               "failed": int(len(g) - len(ok))}
        for col in ("NOx_pct", "FQ_pct", "load_error_pp"):
            row[f"{col}_nominal"] = float(nom[col].iloc[0]) if len(nom) else math.nan
            x = ok[col].to_numpy(dtype=float)
            row[f"{col}_median"] = float(np.median(x)) if len(x) else math.nan
            row[f"{col}_p10"] = float(np.percentile(x, 10)) if len(x) else math.nan
            row[f"{col}_p90"] = float(np.percentile(x, 90)) if len(x) else math.nan
            row[f"{col}_worst"] = float(np.max(x)) if len(x) else math.nan
        if label != "BM":
            less = (ok.NOx_pct < 0) & (ok.FQ_pct < 0)
            row["less_NOx_and_fuel"] = int(less.sum())
            row["beats_BM_on_NOx_and_fuel"] = int((less & (ok.load_error_pp <= 0.1)).sum())
        else:
            row["less_NOx_and_fuel"] = row["beats_BM_on_NOx_and_fuel"] = None
        row["abs_load_error_pct_median"] = float(ok["load_error_pct"].median()) if len(ok) else math.nan
        row["nox_violations"] = int(ok["nox_violations"].sum())
        row["engines_over_nox_limit"] = int((ok["nox_violations"] > 0).sum())
        row["short_at_fq_max_cycles"] = int(ok["short_at_fq_max_cycles"].sum())
        row["fallbacks"] = int(ok.get("ctrl_fallbacks", pd.Series(dtype=float)).fillna(0).sum())
        rows.append(row)
    return pd.DataFrame(rows)


def drivers(df: pd.DataFrame, engines: list[dict[str, Any]], top: int = 2) -> pd.DataFrame:
    """What decides each controller's outcome over the engines: per scenario, controller and figure
    (its own absolute load error, cumulative NOx and NOx-limit violations), the plant parameters with
    the largest rank correlation (Spearman) with that figure over the engines."""
    par = pd.DataFrame([{"engine": int(e["engine"]), **e["parameters"]} for e in engines])
    names = [c for c in par.columns if c != "engine"]
    d = df[(df["error"] == "") & (df.engine != -1)].merge(par, on="engine")
    rows = []
    for (scenario, label), g in d.groupby(["scenario", "controller"], sort=False):
        for fig in ("load_error_pct", "cum_nox_ppm_s", "nox_violations"):
            y = g[fig].rank()
            rho = {n: float(y.corr(g[n].rank())) for n in names if g[n].nunique() > 1 and y.nunique() > 1}
            best = sorted(rho.items(), key=lambda kv: -abs(kv[1]))[:top]
            rows.append({"scenario": scenario, "controller": label, "figure": fig,
                         "largest rank correlations": "; ".join(f"{n} {r:+.2f}" for n, r in best) or "-"})
    return pd.DataFrame(rows)


def worst_engines(df: pd.DataFrame) -> dict[str, tuple[int, str]]:
    """Each controller's worst engine and scenario: the largest load error against the BM on it."""
    out = {}
    for label, g in df[(df.controller != "BM") & (df["error"] == "") & (df.engine != -1)].groupby("controller",
                                                                                              sort=False):
        r = g.loc[g["load_error_pp"].idxmax()]
        out[label] = (int(r["engine"]), str(r["scenario"]))
    return out


def answer(table: pd.DataFrame) -> str:
    """The study's answer in a few sentences, from the summary table's numbers."""
    def f(v: float, d: int = 1) -> str:
        return f"{v:+.{d}f}"

    parts = []
    for scenario, g in table.groupby("scenario", sort=False):
        by = {r.controller: r for r in g.itertuples(index=False)}
        text = f"**{scenario}**:"
        if "LPV-MPC" in by:
            r = by["LPV-MPC"]
            text += (f" on the median engine the LPV-MPC has NOx {f(r.NOx_pct_median)} % and fuel "
                     f"{f(r.FQ_pct_median, 2)} % against the BM on the same engine (nominal engine: "
                     f"{f(r.NOx_pct_nominal)} %, {f(r.FQ_pct_nominal, 2)} %), load error {f(r.load_error_pp_median, 2)}"
                     f" pp (nominal {f(r.load_error_pp_nominal, 2)}); it beats the BM on NOx and fuel at once, "
                     f"tracking no worse, on {int(r.beats_BM_on_NOx_and_fuel)} of {r.engines} engines (less NOx and "
                     f"less fuel at any tracking: {int(r.less_NOx_and_fuel)}).")
        others = [r for r in by.values() if r.controller != "BM"]
        if others:
            best = max(others, key=lambda r: r.beats_BM_on_NOx_and_fuel)
            text += (" No controller beats the BM on NOx and fuel at once, tracking no worse, on any engine." if not
                     best.beats_BM_on_NOx_and_fuel else
                     f" The one that does so on the most engines is {best.controller} "
                     f"({int(best.beats_BM_on_NOx_and_fuel)} of {best.engines}).")
        if "BM" in by:
            bm = by["BM"]
            cells = [f"the BM on {bm.engines_over_nox_limit} of {bm.engines} engines ({bm.nox_violations} cycles)"]
            cells += [f"{r.controller} on {r.engines_over_nox_limit} ({r.nox_violations})" for r in others]
            text += " Above the NOx limit: " + "; ".join(cells) + "."
        parts.append(text)
    return "\n".join(f"- {p}" for p in parts)


# ------------------------------------------------------------------------------------------ figures, report
def figures(df: pd.DataFrame, out: Path) -> list[Path]:
    """NOx vs fuel per engine coloured by controller, and the load-error distributions, per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..sim.plots import COLOURS

    paths = []
    ok = df[(df["error"] == "") & (df.controller != "BM") & (df.engine != -1)]
    for scenario, g in ok.groupby("scenario", sort=False):
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
        labels = list(dict.fromkeys(g.controller))
        for label in labels:
            s = g[g.controller == label]
            ax1.scatter(s.FQ_pct, s.NOx_pct, s=14, alpha=0.75, label=label, color=COLOURS.get(label))
        ax1.axhline(0, color="k", lw=0.8)
        ax1.axvline(0, color="k", lw=0.8)
        ax1.set_xlabel("fuel against the BM on the same engine [%]")
        ax1.set_ylabel("NOx against the BM on the same engine [%]")
        ax1.set_title(f"{scenario}: one point per engine and controller")
        ax1.legend(fontsize=7)
        ax2.boxplot([g[g.controller == label].load_error_pp.to_numpy() for label in labels])
        ax2.set_xticks(range(1, len(labels) + 1), [lb.replace(" (", "\n(") for lb in labels], fontsize=7)
        ax2.axhline(0, color="k", lw=0.8)
        ax2.set_ylabel("load error minus the BM's on the same engine [pp]")
        ax2.set_title(f"{scenario}: load error over the engines")
        fig.tight_layout()
        p = out / f"population_{scenario}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def worst_figures(df: pd.DataFrame, engines: list[dict[str, Any]], out: Path, python: bool, cycles: int,
                  transient_cycles: int, fmu_dir: Path | None = None) -> list[Path]:
    """Each controller's worst engine as the paper's six panels, the BM on the same engine beside it
    (the two runs redone here: the same seeds give the same runs)."""
    from ..sim.master import simulate
    from ..sim.plots import six_panel

    by_id = {int(e["engine"]): e for e in engines}
    plant = "EnginePlant" if python else "EnginePlantNative"
    paths = []
    for label, (k, scenario) in worst_engines(df).items():
        names = [plant, CONTROLLERS["BM"][1 if python else 0], CONTROLLERS[label][1 if python else 0]]
        fp = ({n: str(v) for n, v in ensure_built(names).items()} if fmu_dir is None
              else {n: str(Path(fmu_dir) / f"{n}.fmu") for n in names})
        case = next(c for c in CASES if c.name == scenario)
        runs = {}
        for lab in ("BM", label):
            job = jobs_for([by_id[k]], [lab], fp, plant, python, cycles, transient_cycles)
            job = [j for j in job if j.case == case][0]
            runs[lab] = simulate(job.scenario).data
        p = six_panel(runs, out / f"worst_{_slug(label)}.png",
                      f"{label}: its worst engine (#{k}, {scenario}), the BM on the same engine")
        paths.append(p)
    return paths


def _slug(label: str) -> str:
    return "_".join("".join(c if c.isalnum() else " " for c in label).split())


def write_report(df: pd.DataFrame, table: pd.DataFrame, shift: pd.DataFrame, why: pd.DataFrame, out: Path,
                 figs: list[Path], elapsed_s: float, argv: list[str], n_engines: int, throughput: float) -> Path:
    """``population.md`` (the answer, the summary tables, the figures) beside ``engines.csv``."""
    def cell(r: pd.Series, col: str, digits: int) -> str:
        if math.isnan(r[f"{col}_median"]):
            return "-"
        f = f"{{:+.{digits}f}}".format
        v = {k: f(r[f"{col}_{k}"]) for k in ("median", "p10", "p90", "worst", "nominal")}
        return f"{v['median']} ({v['p10']} to {v['p90']}), worst {v['worst']}; nominal {v['nominal']}"

    show = pd.DataFrame([{"scenario": r.scenario, "controller": r.controller, "engines": r.engines,
                          "NOx %": cell(r, "NOx_pct", 1), "fuel %": cell(r, "FQ_pct", 2),
                          "load error pp": cell(r, "load_error_pp", 2),
                          "beats BM on NOx and fuel (any tracking)": "-" if r.controller == "BM" else
                          f"{int(r.beats_BM_on_NOx_and_fuel)} ({int(r.less_NOx_and_fuel)})",
                          "NOx violations (engines)": f"{r.nox_violations} ({r.engines_over_nox_limit})",
                          "short at full fuel": r.short_at_fq_max_cycles,
                          "fallbacks": r.fallbacks} for _, r in table.iterrows()])
    lines = [f"Generated by `{provenance_command('python -m cosim population', argv)}` "
             f"({n_engines} engines, {len(df)} closed loops).", "",
             "### The answer", "", answer(table), "",
             "### Against the BM on the same engine", "",
             "NOx and fuel in %, load error in percentage points (the controller's minus the BM's), each per "
             "engine: the median over the engines (p10 to p90), the worst (the largest), and the same figure on "
             "the nominal engine (default parameters, run beside the population). *Beats BM on NOx and fuel*: "
             "the engines with less NOx and less fuel than the BM and a load error at most 0.1 pp above it (in "
             "brackets: less NOx and less fuel at any load error; less fuel can mean less torque delivered). "
             "NOx violations: cycles above the limit summed over the engines (the engines with any); cycles short "
             "of the torque reference at full fuel and fallbacks: sums over the engines.", "",
             markdown_table(show), "",
             "### What decides the outcome", "",
             "Over the engines, the plant parameters most strongly rank-correlated (Spearman) with each "
             "controller's own load error, cumulative NOx and NOx-limit violations (a dash: the figure does not "
             "vary, e.g. no violation on any engine).", "",
             markdown_table(why), "",
             "### The imitation on engines it was not trained on", "",
             "How far each network's moves stray from those of the LPV-MPC it imitates, on the same engine and "
             "reference, each in its own closed loop (RMSE of FQ, SOI and VGT over the command's range in the "
             "paper's constraint table, in %), and what that "
             "costs against that LPV-MPC (NOx and fuel in %, load error in pp); the nominal engine's value beside "
             "the population's median, p90 and worst (the largest in absolute value).", "",
             markdown_table(shift), "",
             *[f"![{p.stem}]({p.name})" for p in figs], "",
             f"Run time: {elapsed_s:.0f} s; throughput {throughput:.0f} engine cycles per second per core.", ""]
    path = out / "population.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m cosim population", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/population"),
                    help="output folder (default results/population, relative to the working directory)")
    ap.add_argument("--population", type=Path, default=POPULATION_FILE,
                    help=f"population file (default {repo_relative(POPULATION_FILE)})")
    ap.add_argument("--draw", action="store_true",
                    help="draw the population anew (--size, --seed) into --population and stop")
    ap.add_argument("--size", type=int, default=POPULATION_SIZE, help=f"engines drawn (default {POPULATION_SIZE})")
    ap.add_argument("--seed", type=int, default=POPULATION_SEED, help=f"population seed (default {POPULATION_SEED})")
    ap.add_argument("--engines", type=int, default=None, help="run N engines only (default all)")
    ap.add_argument("--from-engine", type=int, default=0,
                    help="start at this engine (e.g. the first one a network trained with train-imitation "
                         "--population-engines K has not seen: K)")
    ap.add_argument("--network", type=Path, default=None,
                    help="also run this imitation network (train-imitation's .safetensors), beside the shipped ones")
    ap.add_argument("--controllers", nargs="+", default=None, help=f"labels (default all: {', '.join(CONTROLLERS)})")
    ap.add_argument("--python", action="store_true", help="the Python FMUs instead of the native ones")
    ap.add_argument("--cycles", type=int, default=N_CYCLES, help=f"cycles at 1500 and 1200 rpm (default {N_CYCLES})")
    ap.add_argument("--transient-cycles", type=int, default=TRANSIENT_CYCLES,
                    help=f"cycles of the transient scenario (default {TRANSIENT_CYCLES}; 0: skip it)")
    ap.add_argument("--executor", choices=("inprocess", "processes", "dask"), default="processes")
    ap.add_argument("--address", default=None, help="Dask scheduler address for --executor dask")
    ap.add_argument("--fmu-dir", type=Path, default=None, help="use the FMUs in this folder (default: build/fmus)")
    ap.add_argument("--artifacts", type=Path, default=None,
                    help="the artifacts --network's FMUs are built with (default: the shipped ones)")
    ap.add_argument("--no-figures", action="store_true", help="tables only")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.draw:
        doc = write_population(args.population, args.size, args.seed, argv)
        print(f"{len(doc['engines'])} engines (seed {args.seed}) -> {repo_relative(args.population, True)}")
        return 0
    for key, v, low in (("--cycles", args.cycles, 1), ("--transient-cycles", args.transient_cycles, 0),
                        ("--engines", args.engines if args.engines is not None else 1, 1)):
        if v < low:
            raise bad_value("population", key, v, f"allowed: an integer >= {low}")
    if args.from_engine < 0:
        raise bad_value("population", "--from-engine", args.from_engine, "allowed: an integer >= 0")
    engines = load_population(args.population)[args.from_engine:]
    engines = engines[: args.engines] if args.engines is not None else engines
    if not engines:
        raise bad_value("population", "--from-engine", args.from_engine, "the population has no engine from there")
    network = network_fmus(args.network, args.out / "network", args.artifacts) if args.network else None
    t0 = time.perf_counter()
    df = run_population(engines, args.controllers, args.python, args.cycles, args.transient_cycles, args.executor,
                        args.address, not args.no_progress, args.fmu_dir, network=network)
    elapsed = time.perf_counter() - t0
    cycles = float(df["cycles"].fillna(0).sum())
    workers = 1 if args.executor == "inprocess" else (os.cpu_count() or 1)
    throughput = cycles / elapsed / workers
    args.out.mkdir(parents=True, exist_ok=True)
    shift = imitation_shift(df)
    shift.to_csv(args.out / "imitation_shift.csv", index=False)
    shift_summary = shift_table(shift) if len(shift) else pd.DataFrame()
    df = df.drop(columns=["applied"], errors="ignore")
    df.to_csv(args.out / "engines.csv", index=False)
    table = summary_table(df)
    table.to_csv(args.out / "summary.csv", index=False)
    figs = [] if args.no_figures else figures(df, args.out) + worst_figures(
        df, engines, args.out, args.python, args.cycles, args.transient_cycles, args.fmu_dir)
    why = drivers(df, engines)
    why.to_csv(args.out / "drivers.csv", index=False)
    report = write_report(df, table, shift_summary, why, args.out, figs, elapsed, argv, len(engines), throughput)
    (args.out / "run.json").write_text(json.dumps({"seconds": elapsed, "closed_loops": len(df), "cycles": cycles,
                                                   "workers": workers, "cycles_per_s_per_core": throughput},
                                                  indent=2) + "\n")
    failed = df[df["error"] != ""]
    for _, r in failed.iterrows():
        print(f"warning: {r.controller} on engine {r.engine} ({r.scenario}) stopped early: {r.error.splitlines()[0]}",
              file=sys.stderr)
    pd.set_option("display.width", 220)
    print(table[["scenario", "controller", "NOx_pct_median", "FQ_pct_median", "load_error_pp_median",
                 "load_error_pp_worst", "beats_BM_on_NOx_and_fuel", "nox_violations", "fallbacks"]].to_string(
        index=False, float_format=lambda v: f"{v:8.2f}", na_rep="-"))
    print(f"\n{len(df)} closed loops, {cycles:.0f} engine cycles in {elapsed:.1f} s: "
          f"{throughput:.0f} cycles/s per core; report: {report}")
    return 0

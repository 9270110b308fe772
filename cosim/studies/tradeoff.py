"""``python -m cosim tradeoff``: the NOx-fuel trade-off of every controller family, not one point.

The results table of ``python -m cosim compare`` rests on one weight choice. Here
each family is swept along its own NOx-fuel trade-off and run on the unseen
reference of the comparison (seed 20221, 1200 cycles) at 1500 and 1200 rpm,
through the executor (local processes by default, ``--executor dask``), on
EnginePlantNative.fmu where a C compiler builds it (else EnginePlant.fmu: the
same numbers bit for bit, noise off):

- **LMPC and LPV-MPC** (LinearMPC.fmu, LpvMPC.fmu): the NOx weight ``w_nox`` is
  swept as a factor of its default (0.0004 1/ppm^2; factors 0 to 1, 12 points by
  default) with the fuel weight ``w_fuel`` (0.00054 1/mg^2) and the tracking
  weight ``w_torque`` (0.009 1/(N*m)^2) held at the FMUs' defaults, i.e. the
  ratio w_nox / w_fuel runs from 0 (fuel only) to the shipped value. Above
  factor 1 the NOx term starts to win over tracking and the load error grows
  toward the paper's "within 5 %" (measure it with ``--weights 3 --imitation none``),
  so the sweep stops at the shipped weights; every row reports its load error
  and whether it is within 5 %.
- **Benchmark ECU, calibrated on the plant**: the procedure of
  ``python -m cosim calibrate-benchmark`` (``cosim.studies.benchmark_calibration.calibrate``,
  best fuel per node within the NOx target) at NOx targets of 0.6x to 1.4x the
  production level of the CSV (``ProductionNox``); a scaled target is capped at
  the paper's 500 ppm engine-out limit (which every controller here is held
  to: the MPCs by their NOx constraint), so the 1.0x maps are the shipped ones.
  The 1.0x BM is the reference (0 %, 0 %) of every number here.
  Only the test speeds are calibrated (each speed is calibrated independently,
  so these rows equal those of the full map).
- **Benchmark ECU, production schedule** (the benchmark as it stood in the
  paper: a production-like calibration *not* optimised on our plant): SOI and
  VGT from the fixed schedule that stands in for the production ECU in the
  plant's calibration (``cosim.studies.plant_calibration.production_soi_deg_atdc`` and
  ``production_vgt_pct_open``), FQ at each node the amount that gives the
  demanded torque on the plant's steady state under that schedule (the same
  FQ-for-torque rule as the calibrated maps), and the calibrated maps' smoke
  limiter, rate limits and command box. Written as a BenchmarkECU maps file
  and run as BenchmarkECU.fmu built from it (``cosim.fmubuild.build.build_fmu(...,
  artifact_dir=...)``).
- **Imitative LPV-MPC** at two of the swept weightings: the LSTM trained by
  ``python -m cosim train-imitation`` with that expert
  (``--mpc-parameter w_nox=...``; the pipeline's full recipe without DAgger, as
  the shipped network; ``--imitation quick`` for a fast small run), plus the
  network of the artifact folder (default weights) when it has one.

Outputs (``--out``, default ``results/tradeoff`` under the working directory): ``tradeoff_points.csv`` (one
row per run), ``tradeoff_curves.csv`` (each family's fuel at equal NOx),
``report.md``, ``tradeoff_<speed>rpm.png`` (NOx % vs fuel %, each family a
curve, load error as marker colour, both benchmark points, the paper's
points), and ``bm/`` and ``imitation/`` with the maps and networks used.
Metrics are those of ``cosim.sim.metrics``: cumulative NOx and fuel relative to
the production-level BM, load error absolute and in pp against that BM.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers_fmu.benchmark import BenchmarkMaps
from controllers_fmu.mpc.fmu_parameters import MPC_PARAMETERS

from ..common.paper import PAPER_TABLE
from ..common.provenance import git_commit, provenance_command
from ..fmubuild.build import DEFAULT_DEST, REPO, SPECS, build_fmu, ensure_built
from ..sim.executor import make_executor, run_scenarios
from ..sim.metrics import NOX_LIMIT_PPM, summary
from .benchmark_calibration import CalibrationSettings, ProductionNox, calibrate
from .experiments import N_CYCLES, SPEEDS_RPM, UNSEEN_SEED, Case, compare_scenario, markdown_table
from .plant_calibration import (
    DATA_CSV,
    fuel_for_torque,
    production_soi_deg_atdc,
    production_vgt_pct_open,
)
from .plant_maps import comma_floats

_DEFAULTS = {name: default for name, default, _ in MPC_PARAMETERS}
W_NOX_DEFAULT: float = float(_DEFAULTS["w_nox"])
W_FUEL_DEFAULT: float = float(_DEFAULTS["w_fuel"])
W_TORQUE_DEFAULT: float = float(_DEFAULTS["w_torque"])

#: w_nox as a factor of its default (w_fuel, w_torque fixed): 0 = fuel only, 1 = the shipped MPCs
WEIGHT_FACTORS: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0)
#: NOx target of the calibrated BM as a factor of the production level
NOX_SCALES: tuple[float, ...] = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.4)
#: weightings (of WEIGHT_FACTORS) at which an imitation network is trained
IMITATION_FACTORS: tuple[float, ...] = (0.03, 0.1)
LOAD_ERROR_LIMIT_PCT = 5.0  #: the paper's "tracking within 5 %"

MPC_FAMILIES: dict[str, str] = {"LMPC": "LinearMPC", "LPV-MPC": "LpvMPC"}
BM_CAL = "BM (calibrated on the plant)"
BM_PROD = "BM (production schedule)"
IMITATION = "Imitative LPV-MPC"
#: family -> (colour, marker, line style) of the figure
STYLE: dict[str, tuple[str, str, str]] = {
    "LMPC": ("tab:blue", "o", "-"), "LPV-MPC": ("tab:red", "D", "-"),
    BM_CAL: ("tab:gray", "s", "--"), IMITATION: ("tab:purple", "v", ""),
}


@dataclass(frozen=True)
class Point:
    """One controller setting of the trade-off."""

    family: str
    label: str
    fmu: str  #: FMU file
    parameters: dict[str, Any] = field(default_factory=dict)
    w_nox_factor: float = float("nan")
    nox_scale: float = float("nan")


@dataclass(frozen=True)
class TradeoffConfig:
    """What is swept and how each point is run."""

    weight_factors: tuple[float, ...] = WEIGHT_FACTORS
    nox_scales: tuple[float, ...] = NOX_SCALES
    imitation_factors: tuple[float, ...] = IMITATION_FACTORS
    imitation: str = "full"  #: "full" (pipeline recipe, no DAgger), "quick" or "none"
    speeds_rpm: tuple[float, ...] = SPEEDS_RPM
    n_cycles: int = N_CYCLES
    seed: int = UNSEEN_SEED
    quick_calibration: bool = False  #: the coarse search of ``calibrate-benchmark --quick``
    jobs: int = 2  #: calibration worker processes

    def __post_init__(self) -> None:
        if 1.0 not in self.nox_scales:
            raise ValueError("nox_scales must contain 1.0: the production-level BM is the reference")
        missing = [f for f in self.imitation_factors if f not in self.weight_factors]
        if missing and self.imitation != "none":
            raise ValueError(f"imitation factors {missing} are not swept weightings {self.weight_factors}")
        if self.imitation not in ("full", "quick", "none"):
            raise ValueError(f"imitation must be full, quick or none, got {self.imitation!r}")


QUICK = TradeoffConfig(weight_factors=(0.0, 0.03, 0.3), nox_scales=(0.8, 1.0, 1.2), imitation_factors=(0.03,),
                       imitation="quick", n_cycles=300, quick_calibration=True)


def mpc_parameters(factor: float) -> dict[str, float]:
    """The MPC FMU parameters of one swept weighting."""
    return {"w_nox": W_NOX_DEFAULT * factor, "w_fuel": W_FUEL_DEFAULT, "w_torque": W_TORQUE_DEFAULT}


def _fx(v: float) -> str:
    return f"x{v:g}"


# ----------------------------------------------------------------------------- benchmarks
def scaled_nox_target(nox: Callable[[float, float], float], scale: float,
                      ceiling_ppm: float = NOX_LIMIT_PPM) -> Callable[[float, float], float]:
    """``scale`` x the production NOx level, capped at ``ceiling_ppm`` unless the unscaled level is higher."""
    def target(torque_Nm: float, speed_rpm: float) -> float:
        base = nox(torque_Nm, speed_rpm)
        return min(scale * base, max(ceiling_ppm, base))

    return target


def calibration_settings(quick: bool) -> CalibrationSettings:
    """The settings of ``calibrate-benchmark`` (``--quick``: its coarse search)."""
    s = CalibrationSettings()
    return replace(s, coarse_soi=5, coarse_vgt=3, coarse_fuel=6, soi_step_min_deg=1.0) if quick else s


def calibrated_benchmarks(cfg: TradeoffConfig, out: Path, command: str) -> dict[float, BenchmarkMaps]:
    """The BM calibrated at each NOx scale on the test speeds; maps written to ``out/nox_x<scale>/``."""
    s = calibration_settings(cfg.quick_calibration)
    nox = ProductionNox(DATA_CSV, s.low_speed, s.nox_ceiling_ppm)
    speeds = tuple(sorted(cfg.speeds_rpm))
    maps: dict[float, BenchmarkMaps] = {}
    for scale in cfg.nox_scales:
        prov = {"command": command, "git_commit": git_commit(), "nox_target_scale": scale,
                "nox_target": f"{scale:g} x the production NOx level of cosim/data/{DATA_CSV.name} "
                              f"(cosim.studies.benchmark_calibration.ProductionNox), capped at the "
                              f"{NOX_LIMIT_PPM:g} ppm limit",
                "procedure": "cosim.studies.benchmark_calibration.calibrate (see its module docstring)"}
        m = calibrate(None, scaled_nox_target(nox, scale), speeds=speeds, settings=s,
                      jobs=max(1, min(cfg.jobs, len(speeds))), provenance=prov)
        m.save(out / f"nox_{_fx(scale)}" / "benchmark_maps.json")
        maps[scale] = m
    return maps


def production_schedule_maps(reference: BenchmarkMaps, command: str = "") -> BenchmarkMaps:
    """BenchmarkECU maps from the fixed production-like SOI/VGT schedule (not optimised on the plant).

    At each node of ``reference``'s axes: FQ that gives the demanded torque on the plant's
    steady state under the schedule (``fuel_for_torque``), clamped to the FQ box; SOI and VGT
    from the schedule at that FQ and speed, clipped to the box; smoke limiter, rate limits and
    command box of ``reference``."""
    from fmus.engine import EngineParams

    from ..sim.fmu_plant import steady_state  # fmus.engine.steady_state's numbers, on the C plant where built

    params = EngineParams()
    box = reference.box
    tabs: dict[str, list[list[float]]] = {k: [] for k in ("fuel_mg", "soi_deg_atdc", "vgt_pct_open")}
    keys = ("torque_Nm", "nox_ppm", "lambda_air", "p_man_kPa", "bsfc_g_kWh", "p_cyl_max_bar")
    ss: dict[str, list[list[float]]] = {k: [] for k in keys}
    for n in reference.speed_rpm:
        rows: dict[str, list[float]] = {k: [] for k in (*tabs, *keys)}
        for td in reference.torque_demand_Nm:
            fq = float(np.clip(fuel_for_torque(td, n, params), *box.fuel_mg))
            soi = float(np.clip(production_soi_deg_atdc(fq, n), *box.soi_deg_atdc))
            vgt = float(np.clip(production_vgt_pct_open(fq, n), *box.vgt_pct_open))
            o = steady_state(fq, soi, vgt, n, params)
            for k, v in zip(tabs, (fq, soi, vgt), strict=True):
                rows[k].append(v)
            for k in keys:
                rows[k].append(float(o[k]))
        for k in tabs:
            tabs[k].append(rows[k])
        for k in keys:
            ss[k].append(rows[k])
    prov = {"command": command, "git_commit": git_commit(),
            "procedure": "production-like schedule of the plant calibration (cosim.studies.plant_calibration."
                         "production_soi_deg_atdc / production_vgt_pct_open: SOI 0 aTDC up to 25 mg retarded to 4 "
                         "at 85 mg, 0.5 CAD earlier per 100 rpm below 1500; VGT 85 - 0.10 FQ % open), NOT optimised "
                         "on the plant; FQ per node solved for the torque demand on the plant's steady state "
                         "under that schedule (cosim.studies.plant_calibration.fuel_for_torque), clamped to the FQ "
                         "box; "
                         "smoke limiter, rate limits and command box of the calibrated production-level maps"}
    calib = {"steady_state_at_nodes": ss,
             "layout": "steady_state_at_nodes[key][i][j] at speed_rpm[i], torque_demand_Nm[j]"}
    return BenchmarkMaps(reference.torque_demand_Nm, reference.speed_rpm, tabs["fuel_mg"], tabs["soi_deg_atdc"],
                         tabs["vgt_pct_open"], smoke=reference.smoke, rate=reference.rate, box=box,
                         provenance=prov, calibration=calib)


def build_benchmark(maps_dir: Path) -> Path:
    """BenchmarkECU.fmu built from the ``benchmark_maps.json`` in ``maps_dir`` (into ``maps_dir/fmu``)."""
    return build_fmu(SPECS["BenchmarkECU"], maps_dir / "fmu", artifact_dir=maps_dir)


# ----------------------------------------------------------------------------- imitation
def train_imitation(factor: float, svm_lpv: Path, out: Path, recipe: str) -> Path:
    """Train the imitation network with the LPV-MPC expert at one swept weighting by the
    pipeline (``python -m cosim train-imitation``); returns the folder holding the network."""
    from ..imitation import main as train_main

    art = out / "artifacts"
    argv = ["--expert", "lpv-mpc", "--svm-lpv", str(svm_lpv), "--dagger-rounds", "0", "--out", str(out),
            "--weights", str(art / "imitation_lstm.safetensors"), "--no-progress"]
    argv += [f"--mpc-parameter={k}={v!r}" for k, v in mpc_parameters(factor).items()]
    if recipe == "quick":
        argv += ["--quick", "--no-eval"]
    print(f"$ python -m cosim train-imitation {' '.join(argv)}", flush=True)
    if train_main(argv):
        raise RuntimeError(f"train-imitation at w_nox {_fx(factor)} failed")
    return art


# ----------------------------------------------------------------------------- running
def run_tradeoff(cfg: TradeoffConfig, out: Path, artifacts: Path | None = None, fmu_dir: Path | None = None,
                 executor: str = "processes", address: str | None = None, progress: bool = True,
                 command: str = "python -m cosim tradeoff") -> pd.DataFrame:
    """Calibrate, train, build and run every point at every speed; return the points table."""
    out.mkdir(parents=True, exist_ok=True)
    art = Path(artifacts) if artifacts else REPO / "controllers_fmu" / "artifacts"
    dest = Path(fmu_dir) if fmu_dir else (out / "fmus" if artifacts else DEFAULT_DEST)
    names = ["EnginePlant", "EnginePlantNative", *MPC_FAMILIES.values()]
    has_net = (art / "imitation_lstm.safetensors").exists() and cfg.imitation != "none"
    fmus = {k: str(v) for k, v in ensure_built(names + (["ImitationMPC"] if has_net else []), dest,
                                                 artifact_dir=artifacts).items()}
    points: list[Point] = []
    t0 = time.perf_counter()
    bms = calibrated_benchmarks(cfg, out / "bm", command)
    for scale in cfg.nox_scales:
        points.append(Point(BM_CAL, f"BM, NOx target {_fx(scale)}",
                            str(build_benchmark(out / "bm" / f"nox_{_fx(scale)}")), nox_scale=scale))
    prod_dir = out / "bm" / "production_schedule"
    production_schedule_maps(bms[1.0], command).save(prod_dir / "benchmark_maps.json")
    points.append(Point(BM_PROD, "BM, production schedule", str(build_benchmark(prod_dir))))
    print(f"benchmarks: {len(cfg.nox_scales)} calibrations + production schedule in {time.perf_counter() - t0:.1f} s",
          flush=True)
    for fam, fmu in MPC_FAMILIES.items():
        points += [Point(fam, f"{fam}, w_nox {_fx(f)}", fmus[fmu], mpc_parameters(f), w_nox_factor=f)
                   for f in cfg.weight_factors]
    if cfg.imitation != "none":
        for f in cfg.imitation_factors:
            net = train_imitation(f, art / "svm_lpv_1500rpm.npz", out / "imitation" / f"w_nox_{_fx(f)}", cfg.imitation)
            path = build_fmu(SPECS["ImitationMPC"], net.parent / "fmu", artifact_dir=net)
            points.append(Point(IMITATION, f"{IMITATION}, w_nox {_fx(f)}", str(path), w_nox_factor=f))
        if has_net:
            which = "the artifact folder's network" if artifacts else "the shipped network"
            points.append(Point(IMITATION, f"{IMITATION}, w_nox x1 ({which})", fmus["ImitationMPC"],
                                w_nox_factor=1.0))
    # the plant: the C twin where it is built (noise off, the same numbers bit for bit:
    # tests/test_native_twins.py), at a twentieth of the Python FMU's cost per cycle
    plant = fmus.get("EnginePlantNative", fmus["EnginePlant"])
    jobs = [(s, p, compare_scenario(p.label, p.fmu, Case.constant(s), cfg.n_cycles, cfg.seed, plant, p.parameters))
            for s in cfg.speeds_rpm for p in points]
    t0 = time.perf_counter()
    with make_executor(executor, address, max_workers=min(len(jobs), os.cpu_count() or 1)) as ex:
        results = run_scenarios([j[2] for j in jobs], ex, progress)
    print(f"ran {len(jobs)} closed loops in {time.perf_counter() - t0:.1f} s ({executor})", flush=True)
    return points_table([(s, p, r) for (s, p, _), r in zip(jobs, results, strict=True)])


def points_table(runs: list[tuple[float, Point, Any]]) -> pd.DataFrame:
    """One row per run: NOx and fuel relative to the production-level BM at its speed, load error."""
    ref = {s: summary(r.data) for s, p, r in runs if p.family == BM_CAL and p.nox_scale == 1.0}
    rows = []
    for s, p, r in runs:
        m, bm = summary(r.data), ref[s]
        if r.error:
            print(f"warning: {p.label} at {s:.0f} rpm stopped early: {r.error}", file=sys.stderr)
        full = m["cycles"] == bm["cycles"] and not r.error
        rows.append({
            "speed_rpm": int(s), "family": p.family, "label": p.label,
            "w_nox_factor": p.w_nox_factor, "w_nox": p.parameters.get("w_nox", np.nan),
            "w_fuel": p.parameters.get("w_fuel", np.nan), "w_torque": p.parameters.get("w_torque", np.nan),
            "nox_target_scale": p.nox_scale,
            "NOx_pct": (m["cum_nox_ppm_s"] / bm["cum_nox_ppm_s"] - 1.0) * 100.0 if full else np.nan,
            "FQ_pct": (m["cum_fuel_mg"] / bm["cum_fuel_mg"] - 1.0) * 100.0 if full else np.nan,
            "load_error_pp": m["load_error_pct"] - bm["load_error_pct"] if full else np.nan,
            "abs_load_error_pct": m.get("load_error_pct", np.nan),
            "within_5pct": bool(m.get("load_error_pct", np.inf) <= LOAD_ERROR_LIMIT_PCT),
            "nox_violations": m.get("nox_violations", 0), "fallbacks": m.get("ctrl_fallbacks", 0),
            "cum_nox_ppm_s": m.get("cum_nox_ppm_s"), "cum_fuel_mg": m.get("cum_fuel_mg"),
            "cycles": m["cycles"], "error": r.error or "",
        })
    df = pd.DataFrame(rows)
    df["FQ_vs_bm_curve_pp"] = [fuel_gap(df, r) for _, r in df.iterrows()]
    return df


# ----------------------------------------------------------------------------- analysis
def front(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The family's efficient points (no other point has both less NOx and less fuel), by NOx."""
    d = df.dropna(subset=["NOx_pct", "FQ_pct"])
    x, y = d["NOx_pct"].to_numpy(), d["FQ_pct"].to_numpy()
    keep = [i for i in range(len(x)) if not np.any((x <= x[i]) & (y <= y[i]) & ((x < x[i]) | (y < y[i])))]
    order = sorted(keep, key=lambda i: x[i])
    return x[order], y[order]


def fuel_at(fr: tuple[np.ndarray, np.ndarray], nox_pct: float) -> float:
    """Fuel % of a front at a NOx % (linear between its points; NaN outside its NOx range)."""
    x, y = fr
    if len(x) == 0 or not (x[0] <= nox_pct <= x[-1]):
        return float("nan")
    return float(np.interp(nox_pct, x, y))


def fuel_gap(df: pd.DataFrame, row: pd.Series) -> float:
    """Fuel of a point minus that of the calibrated BM curve at the same NOx [pp] (NaN outside it)."""
    bm = df[(df.speed_rpm == row.speed_rpm) & (df.family == BM_CAL)]
    return row.FQ_pct - fuel_at(front(bm), row.NOx_pct)


def curves_table(points: pd.DataFrame, step_pct: float = 5.0) -> pd.DataFrame:
    """Each family's fuel % at equal NOx % (on its front), per speed, over NOx levels in ``step_pct``."""
    fams = [*MPC_FAMILIES, BM_CAL]
    rows = []
    for s, d in points.groupby("speed_rpm"):
        fronts = {f: front(d[d.family == f]) for f in fams}
        lo = min(fr[0][0] for fr in fronts.values() if len(fr[0]))
        hi = max(fr[0][-1] for fr in fronts.values() if len(fr[0]))
        for lvl in np.arange(np.ceil(lo / step_pct) * step_pct, hi + 1e-9, step_pct):
            r: dict[str, Any] = {"speed_rpm": int(s), "NOx_pct": float(lvl)}
            r |= {f"FQ_pct {f}": fuel_at(fronts[f], float(lvl)) for f in fams}
            r["LPV-MPC minus LMPC [pp]"] = r["FQ_pct LPV-MPC"] - r["FQ_pct LMPC"]
            vals = {f: r[f"FQ_pct {f}"] for f in fams if np.isfinite(r[f"FQ_pct {f}"])}
            r["least fuel"] = min(vals, key=vals.get) if vals else ""
            rows.append(r)
    return pd.DataFrame(rows)


def summary_lines(points: pd.DataFrame, curves: pd.DataFrame) -> list[str]:
    """The findings in numbers, per speed: LPV-MPC against LMPC at equal NOx, both MPC
    families and the production-schedule BM against the calibrated-BM curve, each
    imitation network against its expert."""
    out = []
    for s in points.speed_rpm.unique():
        d = points[points.speed_rpm == s]
        c = curves[curves.speed_rpm == s].dropna(subset=["LPV-MPC minus LMPC [pp]"])
        line = [f"- **{s} rpm**:"]
        if len(c):
            diff = c["LPV-MPC minus LMPC [pp]"]
            line.append(f"LPV-MPC minus LMPC fuel at equal NOx "
                        f"({c.NOx_pct.min():+.0f} to {c.NOx_pct.max():+.0f} % NOx): "
                        f"mean {diff.mean():+.2f} pp, from {diff.min():+.2f} to {diff.max():+.2f};")
        for fam in MPC_FAMILIES:
            g = d[d.family == fam].dropna(subset=["FQ_vs_bm_curve_pp"])
            if len(g):
                line.append(f"{fam} vs the calibrated-BM curve {g.FQ_vs_bm_curve_pp.min():+.2f} to "
                            f"{g.FQ_vs_bm_curve_pp.max():+.2f} pp of fuel at equal NOx;")
        for _, r in d[d.family == BM_PROD].iterrows():
            line.append(f"production-schedule BM at NOx {r.NOx_pct:+.1f} %, fuel {r.FQ_pct:+.2f} % "
                        f"({r.FQ_vs_bm_curve_pp:+.2f} pp vs the curve), {r.nox_violations} cycles over "
                        f"{NOX_LIMIT_PPM:g} ppm;")
        lpv = d[d.family == "LPV-MPC"]
        for _, r in d[d.family == IMITATION].iterrows():
            e = lpv[np.isclose(lpv.w_nox_factor, r.w_nox_factor)]
            if len(e):
                line.append(f"imitation at w_nox {_fx(r.w_nox_factor)} minus its expert: NOx "
                            f"{r.NOx_pct - e.NOx_pct.iloc[0]:+.2f} pp, fuel {r.FQ_pct - e.FQ_pct.iloc[0]:+.2f} pp, "
                            f"load error {r.abs_load_error_pct - e.abs_load_error_pct.iloc[0]:+.2f} pp;")
        v = d[d.nox_violations > 0]
        line.append("runs with NOx over the limit: " + (", ".join(f"{r.label} ({r.nox_violations})"
                                                               for _, r in v.iterrows()) or "none") + ".")
        out.append(" ".join(line))
    return out


# ----------------------------------------------------------------------------- figure
def plot_tradeoff(points: pd.DataFrame, speed_rpm: int, path: Path) -> Path:
    """NOx % vs fuel % at one speed: each family a curve, load error as marker colour, both
    benchmark points, the imitation networks beside their experts, the paper's points."""
    from matplotlib.colors import Normalize

    from ..sim.plots import plt

    d = points[points.speed_rpm == speed_rpm]
    norm, cmap = Normalize(0.0, LOAD_ERROR_LIMIT_PCT), "viridis"
    fig, ax = plt.subplots(figsize=(9.5, 7.0))
    sc = None
    for fam, (col, mk, ls) in STYLE.items():
        g = d[d.family == fam].sort_values("nox_target_scale" if fam == BM_CAL else "w_nox_factor")
        if g.empty:
            continue
        if ls:
            ax.plot(g.FQ_pct, g.NOx_pct, ls, color=col, lw=1.2, zorder=1)
        sc = ax.scatter(g.FQ_pct, g.NOx_pct, c=g.abs_load_error_pct, cmap=cmap, norm=norm, marker=mk, s=55,
                        edgecolors=col, linewidths=1.4, zorder=3, label=fam)
        for _, r in g.iterrows():
            tag = _fx(r.nox_target_scale) if fam == BM_CAL else _fx(r.w_nox_factor)
            ax.annotate(tag, (r.FQ_pct, r.NOx_pct), xytext=(4, 3), textcoords="offset points", fontsize=6.5,
                        color=col)
        if fam == IMITATION:  # a dotted line from each network to its expert
            lpv = d[d.family == "LPV-MPC"]
            for _, r in g.iterrows():
                e = lpv[np.isclose(lpv.w_nox_factor, r.w_nox_factor)]
                if len(e):
                    ax.plot([e.FQ_pct.iloc[0], r.FQ_pct], [e.NOx_pct.iloc[0], r.NOx_pct], ":", color=col, lw=1.0)
    over = d[d.nox_violations > 0]
    if len(over):
        ax.scatter(over.FQ_pct, over.NOx_pct, marker="o", s=190, facecolors="none", edgecolors="tab:orange",
                   linewidths=1.3, zorder=2, label=f"NOx > {NOX_LIMIT_PPM:g} ppm in some cycles")
    prod = d[d.family == BM_PROD]
    if len(prod):
        p = prod.iloc[0]
        ax.scatter([p.FQ_pct], [p.NOx_pct], c=[p.abs_load_error_pct], cmap=cmap, norm=norm, marker="*", s=260,
                   edgecolors="k", linewidths=1.0, zorder=4, label=BM_PROD + ": not optimised on the plant")
    ax.scatter([0.0], [0.0], marker="s", s=160, facecolors="none", edgecolors="k", linewidths=1.6, zorder=5,
               label="BM at the production NOx level (reference)")
    paper = PAPER_TABLE.get(float(speed_rpm), {})
    for (lab, (nox, fq, *_)), mk, off in zip(paper.items(), ("o", "D", "v"), ((6, 4), (6, -11), (-100, -4)),
                                            strict=False):
        ax.scatter([fq], [nox], marker=mk, s=70, facecolors="none", edgecolors="k", linewidths=1.2, zorder=4,
                   label=f"paper: {lab} (vs its BM)")
        ax.annotate(f"paper {lab}", (fq, nox), xytext=off, textcoords="offset points", fontsize=7)
        if len(prod):  # the paper's point taken from where its BM stood: our production-schedule BM
            q = prod.iloc[0]
            xq, yq = (((1 + q.FQ_pct / 100) * (1 + fq / 100) - 1) * 100,
                      ((1 + q.NOx_pct / 100) * (1 + nox / 100) - 1) * 100)
            ax.scatter([xq], [yq], marker="x", s=40, color="0.45", zorder=4)
    if len(prod) and paper:
        ax.scatter([], [], marker="x", s=40, color="0.45",
                   label="paper's points re-based on the production-schedule BM")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="load error Σ|T - T_ref| / Σ|T_ref| [%] (marker colour; paper: within 5 %)")
    ax.set_xlabel("cumulative fuel vs the production-level BM [%]")
    ax.set_ylabel("cumulative NOx vs the production-level BM [%]")
    ax.set_title(f"NOx-fuel trade-off at {speed_rpm} rpm (unseen reference; labels: w_nox or NOx-target factor)",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- report
def write_outputs(points: pd.DataFrame, out: Path, cfg: TradeoffConfig, wall_s: float, command: str) -> pd.DataFrame:
    """CSV tables, figures and ``report.md``; returns the curves table."""
    out.mkdir(parents=True, exist_ok=True)
    curves = curves_table(points)
    points.to_csv(out / "tradeoff_points.csv", index=False)
    curves.to_csv(out / "tradeoff_curves.csv", index=False)
    figs = [plot_tradeoff(points, int(s), out / f"tradeoff_{int(s)}rpm.png") for s in cfg.speeds_rpm]
    show = ["speed_rpm", "label", "NOx_pct", "FQ_pct", "load_error_pp", "abs_load_error_pct", "FQ_vs_bm_curve_pp",
            "nox_violations", "fallbacks"]
    n_out = int((~points.within_5pct).sum())
    lines = [
        "## NOx-fuel trade-off (python -m cosim tradeoff)", "",
        f"`{command}`: {len(points)} closed loops of {cfg.n_cycles} cycles on the unseen reference (seed {cfg.seed}); "
        f"wall time {wall_s:.0f} s. LMPC and LPV-MPC: w_nox swept as a factor of its default "
        f"{W_NOX_DEFAULT:g} 1/ppm^2 with w_fuel = {W_FUEL_DEFAULT:g} 1/mg^2 and w_torque = {W_TORQUE_DEFAULT:g} "
        "1/(N*m)^2 fixed; BM calibrated on the plant at NOx targets scaled from the production level; "
        "BM on the production-like schedule not optimised on the plant; imitation networks trained by "
        f"`train-imitation` on the LPV-MPC at w_nox {', '.join(_fx(f) for f in cfg.imitation_factors) or '-'} "
        f"(recipe: {cfg.imitation}).", "",
        "NOx_pct, FQ_pct: cumulative, relative to the BM calibrated at the production NOx level (x1) at the same "
        "speed; load_error_pp: against that BM; abs_load_error_pct: Σ|T - T_ref| / Σ|T_ref|; FQ_vs_bm_curve_pp: "
        "fuel minus that of the calibrated-BM curve at the same NOx (negative: below the curve; blank outside "
        "its NOx range).", "",
        f"Load error above the paper's {LOAD_ERROR_LIMIT_PCT:g} %: {n_out} of {len(points)} runs.", "",
    ]
    lines += ["### In numbers", "", *summary_lines(points, curves), ""]
    for s in cfg.speeds_rpm:
        lines += [f"### {int(s)} rpm", "", markdown_table(points[points.speed_rpm == int(s)][show]), ""]
    lines += ["### Fuel at equal NOx (each family's efficient points, linear between them)", "",
              markdown_table(curves), "", *[f"![{f.stem}]({f.name})" for f in figs], ""]
    (out / "report.md").write_text("\n".join(lines))
    (out / "tradeoff.json").write_text(json.dumps({
        "command": command, "git_commit": git_commit(), "wall_s": wall_s,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
        "points": points.to_dict("records"), "curves": curves.to_dict("records")}, indent=1, default=float))
    return curves


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim tradeoff", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/tradeoff"),
                    help="output folder (default results/tradeoff, relative to the working directory)")
    ap.add_argument("--quick", action="store_true",
                    help="small fast run (tests): 3 weightings, 3 BM targets, 300 cycles, quick calibration "
                         "and imitation at one weighting")
    ap.add_argument("--weights", type=comma_floats, default=None,
                    help=f"w_nox factors, comma-separated (default {','.join(map(str, WEIGHT_FACTORS))})")
    ap.add_argument("--nox-scales", type=comma_floats, default=None,
                    help=f"BM NOx-target factors (default {','.join(map(str, NOX_SCALES))}; must include 1)")
    ap.add_argument("--imitation-weights", type=comma_floats, default=None,
                    help=f"w_nox factors of the imitation networks (default {','.join(map(str, IMITATION_FACTORS))})")
    ap.add_argument("--imitation", choices=("full", "quick", "none"), default=None,
                    help="imitation training recipe (default full: the pipeline's recipe without DAgger)")
    ap.add_argument("--cycles", type=int, default=None, help=f"engine cycles per run (default {N_CYCLES})")
    ap.add_argument("--seed", type=int, default=UNSEEN_SEED, help="seed of the torque reference")
    ap.add_argument("--speeds", type=float, nargs="+", default=None)
    ap.add_argument("--executor", choices=("inprocess", "processes", "dask"), default="processes")
    ap.add_argument("--address", default=None, help="Dask scheduler address for --executor dask")
    ap.add_argument("--artifacts", type=Path, default=None,
                    help="model folder (ARX, SVM-LPV, network; default the shipped controllers_fmu/artifacts)")
    ap.add_argument("--fmu-dir", type=Path, default=None,
                    help="where the plant and MPC FMUs are built (default build/fmus, or OUT/fmus with --artifacts)")
    ap.add_argument("--jobs", type=int, default=2, help="calibration worker processes")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else TradeoffConfig()
    tup = {k: None if v is None else tuple(v) for k, v in (("w", args.weights), ("n", args.nox_scales),
                                                            ("i", args.imitation_weights))}
    over = {"weight_factors": tup["w"], "nox_scales": tup["n"], "imitation_factors": tup["i"],
            "imitation": args.imitation, "n_cycles": args.cycles,
            "speeds_rpm": tuple(args.speeds) if args.speeds else None}
    try:
        cfg = replace(cfg, seed=args.seed, jobs=args.jobs, **{k: v for k, v in over.items() if v is not None})
    except ValueError as exc:
        ap.error(str(exc))
    command = provenance_command("python -m cosim tradeoff", sys.argv[2:] if argv is None else list(argv))
    t0 = time.perf_counter()
    points = run_tradeoff(cfg, args.out, args.artifacts, args.fmu_dir, args.executor, args.address,
                          not args.no_progress, command)
    wall = time.perf_counter() - t0
    curves = write_outputs(points, args.out, cfg, wall, command)
    pd.set_option("display.width", 220)
    fmt = {"float_format": lambda v: f"{v:8.2f}"}
    print(points[["speed_rpm", "label", "NOx_pct", "FQ_pct", "load_error_pp", "abs_load_error_pct",
                  "FQ_vs_bm_curve_pp", "nox_violations"]].to_string(index=False, **fmt))
    print()
    print(curves.to_string(index=False, **fmt))
    print(f"\nreport: {args.out / 'report.md'}  ({wall:.1f} s)")
    return 0

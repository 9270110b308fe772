"""``python -m cosim calibrate-benchmark``: calibrate the benchmark ECU's maps on the plant.

The benchmark (BM) stands for the Cummins production ECU of the paper: open-loop
maps over torque demand x speed. We have no access to those maps, only to 60
steady points of the real engine under its production ECU
(``cosim/data/engine_nox_production.csv``: load, speed, fuel, rail
pressure, NOx, 1500-2500 rpm). So we calibrate maps the way a production
calibration is made, best fuel economy within an emission level, with the
production NOx levels of that file as the emission level, on the plant's
noise-free steady state (``fmus.engine.steady_state``). The procedure:

1. **NOx target surface** NOx_prod(T, n) from the CSV. Loads are converted
   from ft*lbf to N*m (x 1.3558); speeds are binned to the nominal test speeds
   1500, 1750, 2000, 2250, 2500 rpm; repeated (load, speed) points are averaged.
   At each nominal speed NOx is linear in load between the measured loads and
   held at the end values outside them; between nominal speeds it is linear in
   speed; above 2500 rpm it is held.
   **Below 1500 rpm** (no data) the default (``--low-speed extrapolate``)
   continues the data's own speed trend: per torque, a least-squares line in
   speed through the 1500, 1750 and 2000 rpm values, extended downwards, and
   never above a ceiling of 450 ppm (90 % of the paper's 500 ppm engine-out
   limit, the margin a calibrator keeps for engine-to-engine spread). Why: the
   production data show engine-out NOx rising steadily as speed falls at every
   load (by ~25 % per 250 rpm), so a production calibration extended below
   1500 rpm would follow that trend, not stop it at the data's edge; and a
   production ECU does not exceed the engine-out limit in steady state. The
   alternative ``--low-speed hold`` keeps the 1500 rpm level below 1500 rpm
   (a cleaner, less fuel-efficient low-speed calibration) for sensitivity runs.
2. **Grid.** Torque demand 25-400 N*m and speed 1000-2500 rpm (the axes
   below); every node is calibrated independently.
3. **Search box.** FQ 10-80 mg and VGT 70-100 % open as in the paper's
   constraint table (the same fuel and vane authority as the MPCs; 80 mg
   covers the 60-350 N*m references at 1500 rpm); SOI from -10 to +11 CAD
   aTDC (``--soi-min``). The SOI range reaches further advanced than the
   MPCs' -2 because the constraint table is the MPC's design constraint (the
   paper adds its SOI bound for the MPC), not the production ECU's: where the
   best BSFC within the production NOx level lies before -2 CAD aTDC (on the
   plant: the lowest loads at 1500 rpm, -2.5, and most of the map at
   2000-2500 rpm, down to about -8) a production calibration would use it.
   At 1500 and 1200 rpm, the paper's test speeds, the BM's commands in the
   closed loop stay inside the paper's box anyway, and ``--soi-min -2``
   changes its closed-loop NOx and fuel there by less than 0.1 %.
4. **Per node (T_d, n)**: choose SOI and VGT minimising the fuel FQ that
   gives the demanded steady-state torque (at fixed torque and speed the
   least fuel is the best BSFC), subject to
   NOx <= NOx_prod(T_d, n), lambda >= 1.1 * lambda_min of the smoke limiter
   (steady-state smoke margin, so the transient limiter never bites at a
   settled map point), peak cylinder pressure <= 180 bar. FQ is solved for
   the torque demand on the steady-state plant (secant, |T - T_d| < 0.05 N*m);
   The constraints are handled by a penalty in mg-equivalents: 100 per ppm
   of NOx above the target, 1e4 per unit of lambda below its minimum, 100 per
   bar above the pressure limit, 30 per N*m of torque error beyond 0.5 N*m,
   plus the fuel itself (1 per mg; 1 N*m costs ~0.2 mg of fuel, so fuel is
   never traded for torque). So where the demand is reachable it is met at
   the least fuel inside the constraints; where it is not reachable inside
   the FQ box (the top corners of the map) FQ is at its maximum and the NOx
   target is kept unless it costs more than 3.3 N*m per ppm (a full-load
   torque curve under the emission target); an infeasible NOx target gives
   the least-NOx point rather than a failure.
   The search is a coarse grid (SOI x VGT x FQ, FQ interpolated to the demand)
   followed by a compass search on (SOI, VGT) with exact plant evaluations
   (first improvement, fixed order; steps 1.5 CAD and 5 %, halved twice).
5. **Smoke-limiter air estimate.** The ECU's volumetric-efficiency curve
   eta_vol(n) (referred to its assumed charge temperature, 315 K) is the
   least-squares fit of the speed-density estimate to the plant's
   steady-state air mass (lambda * AFR_st * FQ) over the nodes at each speed.
6. **Write** ``controllers_fmu/artifacts/benchmark_maps.json``: the tables,
   the smoke-limiter and rate-limit parameters, the command box, provenance
   (command, git commit, this procedure, the CSV's sha256, no dates) and the
   steady-state results of every node.

It prints the maps, the per-node constraint status, how the BM's steady
state compares with the CSV's production points near 1500 rpm, and how many
plant steady states did not converge within ``max_cycles`` (also stored in the
maps file, ``calibration.steady_state_convergence``).

The plant's steady state is evaluated with ``tol_rel=1e-6`` (results equal to
the default 1e-7 to ~1e-3 N*m and ~1e-2 ppm, 30 % faster). Speeds are
calibrated in parallel worker processes (``--jobs``); each node's result does
not depend on the others, so the output is the same for any ``--jobs``.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers_fmu.benchmark import (
    MAP_NAMES,
    MAPS_FILE,
    BenchmarkMaps,
    CommandBox,
    SmokeLimiter,
)
from fmu_common.signals import CONSTRAINTS
from fmus.engine import SteadyStateTally

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CSV = Path(__file__).resolve().parents[1] / "data" / "engine_nox_production.csv"  #: in-repo copy
DEFAULT_OUT = REPO / "controllers_fmu" / "artifacts" / MAPS_FILE
FT_LBF_TO_NM = 1.3558179483314004
NOMINAL_SPEEDS_RPM = (1500.0, 1750.0, 2000.0, 2250.0, 2500.0)
TORQUE_AXIS_NM = (25.0, 50.0, 75.0, 100.0, 150.0, 200.0, 250.0, 300.0, 350.0, 400.0)
SPEED_AXIS_RPM = (1000.0, 1200.0, 1500.0, 1750.0, 2000.0, 2250.0, 2500.0)

SteadyFn = Callable[[float, float, float, float], dict[str, float]]


@dataclass(frozen=True)
class CalibrationSettings:
    """Settings of the procedure (all in the module docstring)."""

    soi_range_deg: tuple[float, float] = (-10.0, 11.0)  #: CAD aTDC, search range of SOI
    vgt_range_pct: tuple[float, float] = CONSTRAINTS["vgt_pct_open"]  #: % open, paper's constraint table
    fuel_range_mg: tuple[float, float] = CONSTRAINTS["fuel_mg"]  #: mg/cyl/cycle, paper's constraint table
    coarse_soi: int = 8  #: SOI levels of the coarse grid
    coarse_vgt: int = 4  #: VGT levels of the coarse grid
    coarse_fuel: int = 8  #: FQ levels of the coarse grid
    soi_step_min_deg: float = 0.25  #: compass search stops below this SOI step
    torque_tol_Nm: float = 0.05  #: FQ solve tolerance
    lambda_margin: float = 1.10  #: steady-state lambda >= margin * smoke lambda_min
    p_cyl_max_bar: float = 180.0  #: peak cylinder pressure limit [bar], ASSUMED for this engine class
    nox_ceiling_ppm: float = 450.0  #: ceiling of the extrapolated NOx target (90 % of 500 ppm)
    low_speed: str = "extrapolate"  #: "extrapolate" or "hold" below 1500 rpm
    tol_rel: float = 1e-6  #: plant steady-state convergence tolerance


# ----------------------------------------------------------------------------- NOx target
class ProductionNox:
    """NOx_prod(T [N*m], n [rpm]) from the production CSV (procedure step 1)."""

    def __init__(self, csv_path: Path, low_speed: str = "extrapolate", ceiling_ppm: float = 450.0) -> None:
        if low_speed not in ("extrapolate", "hold"):
            raise ValueError(f"low_speed must be 'extrapolate' or 'hold', got {low_speed!r}")
        df = pd.read_csv(csv_path)
        df.columns = ["load_ftlbf", "speed_rpm", "fuel_mg", "rail_psi", "nox_ppm"]
        df["torque_Nm"] = df["load_ftlbf"] * FT_LBF_TO_NM
        df["nominal_rpm"] = (df["speed_rpm"] / 250.0).round() * 250.0
        self.points = df
        self.low_speed = low_speed
        self.ceiling_ppm = float(ceiling_ppm)
        self.curves: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        for n in NOMINAL_SPEEDS_RPM:
            g = df[df["nominal_rpm"] == n].groupby("load_ftlbf", as_index=False)[["torque_Nm", "nox_ppm"]].mean()
            g = g.sort_values("torque_Nm")
            self.curves[n] = (g["torque_Nm"].to_numpy(), g["nox_ppm"].to_numpy())

    def at_nominal(self, torque_Nm: float, n: float) -> float:
        t, x = self.curves[n]
        return float(np.interp(torque_Nm, t, x))

    def __call__(self, torque_Nm: float, speed_rpm: float) -> float:
        ns = NOMINAL_SPEEDS_RPM
        if speed_rpm >= ns[-1]:
            return self.at_nominal(torque_Nm, ns[-1])
        if speed_rpm >= ns[0]:
            vals = [self.at_nominal(torque_Nm, n) for n in ns]
            return float(np.interp(speed_rpm, ns, vals))
        base = self.at_nominal(torque_Nm, ns[0])
        if self.low_speed == "hold":
            return base
        x = np.array(ns[:3])
        y = np.array([self.at_nominal(torque_Nm, n) for n in ns[:3]])
        # the least-squares line's slope [ppm/rpm] (negative: NOx rises as speed falls), its sums exactly
        # rounded: np.polyfit's LAPACK solve sums in the order of the OpenBLAS kernel
        dx, dy = x - math.fsum(x) / len(x), y - math.fsum(y) / len(y)
        slope = math.fsum(dx * dy) / math.fsum(dx * dx)
        return float(min(max(base + slope * (speed_rpm - ns[0]), 0.0), max(self.ceiling_ppm, base)))


# ----------------------------------------------------------------------------- plant access
def plant_steady_state(tol_rel: float = 1e-6) -> SteadyFn:
    """The plant's noise-free steady state, ``fmus.engine.steady_state`` at ``tol_rel`` (computed on the C plant
    where it is built: ``cosim.sim.fmu_plant.steady_state``, the same numbers)."""
    from ..sim.fmu_plant import steady_state

    def fn(fuel_mg: float, soi_deg_atdc: float, vgt_pct_open: float, speed_rpm: float) -> dict[str, float]:
        return steady_state(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm, tol_rel=tol_rel)

    return fn


def _eval(fn: SteadyFn, fuel: float, soi: float, vgt: float, n: float) -> dict[str, float]:
    o = fn(float(fuel), float(soi), float(vgt), float(n))
    return {k: float(o[k]) for k in ("torque_Nm", "nox_ppm", "lambda_air", "p_man_kPa", "bsfc_g_kWh")
            } | {"p_cyl_max_bar": float(o.get("p_cyl_max_bar", 0.0)),
                 "converged": bool(getattr(o, "converged", True))}


# ----------------------------------------------------------------------------- one speed
def _penalty(r: dict[str, float], torque_d: float, cap: float, lam_min: float, s: CalibrationSettings) -> float:
    """Penalty cost [mg-equivalent]: constraint excess (100 per ppm NOx, 1e4 per unit of lambda,
    100 per bar), torque error beyond 0.5 N*m (30 per N*m), then fuel (1 per mg)."""
    t_err = max(0.0, abs(r["torque_Nm"] - torque_d) - 10 * s.torque_tol_Nm)
    return (1e2 * max(0.0, r["nox_ppm"] - cap) + 1e4 * max(0.0, lam_min - r["lambda_air"])
            + 1e2 * max(0.0, r["p_cyl_max_bar"] - s.p_cyl_max_bar) + 30.0 * t_err + r["fuel_mg"])


def _solve_fuel(fn: SteadyFn, soi: float, vgt: float, n: float, torque_d: float, f0: float,
                s: CalibrationSettings) -> dict[str, float]:
    """FQ for the torque demand on the steady-state plant (secant, clamped to the FQ box)."""
    lo, hi = s.fuel_range_mg
    f0 = min(max(f0, lo), hi)
    r0 = _eval(fn, f0, soi, vgt, n) | {"fuel_mg": f0}
    if abs(r0["torque_Nm"] - torque_d) < s.torque_tol_Nm:
        return r0
    f1 = min(max(f0 + (1.0 if f0 + 1.0 <= hi else -1.0), lo), hi)
    r1 = _eval(fn, f1, soi, vgt, n) | {"fuel_mg": f1}
    best = min((r0, r1), key=lambda r: abs(r["torque_Nm"] - torque_d))
    for _ in range(8):
        dt = r1["torque_Nm"] - r0["torque_Nm"]
        slope = dt / (r1["fuel_mg"] - r0["fuel_mg"]) if r1["fuel_mg"] != r0["fuel_mg"] else 0.0
        if not (slope > 0.5):  # torque must rise with fuel; fall back to the nominal ~5 N*m/mg
            slope = 5.0
        f2 = min(max(r1["fuel_mg"] + (torque_d - r1["torque_Nm"]) / slope, lo), hi)
        if f2 == r1["fuel_mg"]:
            break  # stuck at a bound
        r0, r1 = r1, _eval(fn, f2, soi, vgt, n) | {"fuel_mg": f2}
        if abs(r1["torque_Nm"] - torque_d) < abs(best["torque_Nm"] - torque_d):
            best = r1
        if abs(r1["torque_Nm"] - torque_d) < s.torque_tol_Nm:
            break
    return best


def calibrate_speed(fn: SteadyFn, n: float, torques: tuple[float, ...], caps: list[float],
                    s: CalibrationSettings, lam_min: float,
                    tally: SteadyStateTally | None = None) -> list[dict[str, Any]]:
    """Calibrate all torque nodes at one speed (procedure step 4); ``tally`` counts the
    steady states evaluated and those that did not converge."""
    if tally is not None:
        fn = tally.counted(fn)
    soi_c = np.linspace(*s.soi_range_deg, s.coarse_soi)
    vgt_c = np.linspace(*s.vgt_range_pct, s.coarse_vgt)
    fq_c = np.linspace(*s.fuel_range_mg, s.coarse_fuel)
    keys = ("torque_Nm", "nox_ppm", "lambda_air", "p_cyl_max_bar")
    grid = {k: np.empty((len(soi_c), len(vgt_c), len(fq_c))) for k in keys}
    for a, soi in enumerate(soi_c):
        for b, vgt in enumerate(vgt_c):
            for c, fq in enumerate(fq_c):
                r = _eval(fn, fq, soi, vgt, n)
                for k in keys:
                    grid[k][a, b, c] = r[k]
    d_soi0 = (s.soi_range_deg[1] - s.soi_range_deg[0]) / (s.coarse_soi - 1) / 2
    d_vgt0 = (s.vgt_range_pct[1] - s.vgt_range_pct[0]) / (s.coarse_vgt - 1) / 2
    out = []
    for td, cap in zip(torques, caps, strict=True):
        # coarse: FQ interpolated to the demand along each (SOI, VGT) line
        best_c, best_cost = None, math.inf
        for a, soi in enumerate(soi_c):
            for b, vgt in enumerate(vgt_c):
                tq = grid["torque_Nm"][a, b]
                mono = np.maximum.accumulate(tq)
                fq = float(np.interp(td, mono, fq_c)) if np.all(np.diff(tq) > 0) else float(
                    fq_c[int(np.argmin(np.abs(tq - td)))])
                r = {k: float(np.interp(fq, fq_c, grid[k][a, b])) for k in keys} | {"fuel_mg": fq}
                cost = _penalty(r, td, cap, lam_min, s)
                if cost < best_cost:
                    best_c, best_cost = (float(soi), float(vgt), fq), cost
        assert best_c is not None
        soi, vgt, fq = best_c
        cache: dict[tuple[float, float], dict[str, float]] = {}

        def exact(so: float, vg: float, f_guess: float, cache: dict = cache, td: float = td) -> dict[str, float]:
            key = (round(so, 6), round(vg, 6))
            if key not in cache:
                cache[key] = _solve_fuel(fn, so, vg, n, td, f_guess, s) | {"soi_deg_atdc": so, "vgt_pct_open": vg}
            return cache[key]

        cur = exact(soi, vgt, fq)
        cur_cost = _penalty(cur, td, cap, lam_min, s)
        d_soi, d_vgt = d_soi0, d_vgt0
        while d_soi >= s.soi_step_min_deg:
            moved = False
            for ds, dv in ((d_soi, 0.0), (-d_soi, 0.0), (0.0, d_vgt), (0.0, -d_vgt)):
                so = min(max(cur["soi_deg_atdc"] + ds, s.soi_range_deg[0]), s.soi_range_deg[1])
                vg = min(max(cur["vgt_pct_open"] + dv, s.vgt_range_pct[0]), s.vgt_range_pct[1])
                if (so, vg) == (cur["soi_deg_atdc"], cur["vgt_pct_open"]):
                    continue
                cand = exact(so, vg, cur["fuel_mg"])
                c = _penalty(cand, td, cap, lam_min, s)
                if c < cur_cost - 1e-9:
                    cur, cur_cost, moved = cand, c, True
                    break
            if not moved:
                d_soi, d_vgt = d_soi / 2, d_vgt / 2
        out.append(cur | {"torque_demand_Nm": td, "speed_rpm": n, "nox_target_ppm": cap,
                          "evaluations": len(cache)})
    return out


def _worker(args: tuple[Any, ...]) -> tuple[list[dict[str, Any]], SteadyStateTally]:
    n, torques, caps, s, lam_min = args
    tally = SteadyStateTally()
    return calibrate_speed(plant_steady_state(s.tol_rel), n, torques, caps, s, lam_min, tally), tally


# ----------------------------------------------------------------------------- whole map
def calibrate(
    steady: SteadyFn | None,
    nox_target: Callable[[float, float], float],
    torques: tuple[float, ...] = TORQUE_AXIS_NM,
    speeds: tuple[float, ...] = SPEED_AXIS_RPM,
    settings: CalibrationSettings | None = None,
    smoke: SmokeLimiter | None = None,
    jobs: int = 1,
    provenance: dict[str, Any] | None = None,
) -> BenchmarkMaps:
    """Calibrate the maps; ``steady=None`` uses the plant (and allows ``jobs`` > 1)."""
    s = settings or CalibrationSettings()
    smoke = smoke or SmokeLimiter()
    lam_min = s.lambda_margin * smoke.lambda_min
    caps = {n: [float(nox_target(t, n)) for t in torques] for n in speeds}
    tally = SteadyStateTally()
    if steady is None and jobs > 1:
        from ..sim.executor import make_executor

        with make_executor("processes", max_workers=jobs) as ex:
            done = list(ex.map(_worker, [(n, torques, caps[n], s, lam_min) for n in speeds]))
        rows = [r for r, _ in done]
        for _, t in done:
            tally.merge(t)
    else:
        fn = steady or plant_steady_state(s.tol_rel)
        rows = [calibrate_speed(fn, n, torques, caps[n], s, lam_min, tally) for n in speeds]
    # smoke-limiter VE fit per speed (procedure step 5)
    ve = []
    for n, row in zip(speeds, rows, strict=True):
        m_true = np.array([r["lambda_air"] * smoke.afr_stoich * r["fuel_mg"] for r in row])
        m_sd1 = np.array([replace(smoke, ve_speed_rpm=(0.0, 1.0), ve=(1.0, 1.0)).air_mg(r["p_man_kPa"], n)
                          for r in row])
        # exactly rounded sums (math.fsum), not a BLAS dot, whose summation order follows the OpenBLAS kernel
        ve.append(math.fsum(m_true * m_sd1) / math.fsum(m_sd1 * m_sd1))
    smoke = replace(smoke, ve_speed_rpm=tuple(speeds), ve=tuple(ve))
    box = CommandBox(fuel_mg=s.fuel_range_mg, soi_deg_atdc=s.soi_range_deg, vgt_pct_open=s.vgt_range_pct)
    tab = {k: [[r[k] for r in row] for row in rows] for k in MAP_NAMES}
    node_keys = ("torque_Nm", "nox_ppm", "nox_target_ppm", "lambda_air", "p_man_kPa", "bsfc_g_kWh",
                 "p_cyl_max_bar", "evaluations")
    calib = {
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in s.__dict__.items()},
        "steady_state_at_nodes": {k: [[r[k] for r in row] for row in rows] for k in node_keys},
        "layout": "steady_state_at_nodes[key][i][j] at speed_rpm[i], torque_demand_Nm[j]",
        "steady_state_convergence": {
            "evaluated": tally.evaluated, "not_converged": tally.not_converged,
            "nodes_not_converged": [[r["speed_rpm"], r["torque_demand_Nm"]] for row in rows for r in row
                                    if not r["converged"]]},
    }
    maps = BenchmarkMaps(torques, speeds, tab["fuel_mg"], tab["soi_deg_atdc"], tab["vgt_pct_open"],
                         smoke=smoke, box=box, provenance=dict(provenance or {}), calibration=calib)
    # steady-state smoke-limiter margin at the nodes (the limiter must not bite in steady state)
    ss = calib["steady_state_at_nodes"]
    margin = [[SmokeLimiter.fuel_max_mg(smoke, ss["p_man_kPa"][i][j], n) / maps.fuel_mg[i][j]
               for j in range(len(torques))] for i, n in enumerate(speeds)]
    calib["smoke_limit_over_map_fuel_at_nodes"] = margin
    return maps


# ----------------------------------------------------------------------------- reports
def _table(title: str, maps: BenchmarkMaps, rows: list[list[float]], fmt: str) -> str:
    corner = "rpm \\ N*m"
    head = f"{title}\n  {corner:>10s}" + "".join(f"{t:>8.0f}" for t in maps.torque_demand_Nm)
    lines = [head] + [f"  {n:>10.0f}" + "".join(format(v, fmt) for v in row)
                      for n, row in zip(maps.speed_rpm, rows, strict=True)]
    return "\n".join(lines)


def report(maps: BenchmarkMaps, nox: ProductionNox, steady: SteadyFn | None = None) -> str:
    """The maps, the node status, and the BM at the CSV's production points near 1500 rpm."""
    ss = maps.calibration["steady_state_at_nodes"]
    out = [
        _table("FQ map [mg/cyl/cycle]", maps, [list(r) for r in maps.fuel_mg], "8.2f"),
        _table("SOI map [CAD aTDC]", maps, [list(r) for r in maps.soi_deg_atdc], "8.2f"),
        _table("VGT map [% open]", maps, [list(r) for r in maps.vgt_pct_open], "8.1f"),
        _table("steady-state torque error at the nodes [N*m]", maps,
               [[t - td for t, td in zip(row, maps.torque_demand_Nm, strict=True)] for row in ss["torque_Nm"]], "8.2f"),
        _table("NOx target (from the CSV) [ppm]", maps, ss["nox_target_ppm"], "8.0f"),
        _table("steady-state NOx at the nodes [ppm]", maps, ss["nox_ppm"], "8.0f"),
        _table("steady-state BSFC at the nodes [g/kWh]", maps, ss["bsfc_g_kWh"], "8.0f"),
        _table("steady-state lambda at the nodes [-]", maps, ss["lambda_air"], "8.2f"),
        _table("smoke limit / map FQ at the steady state of the nodes [-] (>1: limiter inactive)", maps,
               maps.calibration["smoke_limit_over_map_fuel_at_nodes"], "8.2f"),
        "smoke limiter VE per speed: " + ", ".join(
            f"{n:.0f}: {v:.3f}" for n, v in zip(maps.smoke.ve_speed_rpm, maps.smoke.ve, strict=True)),
    ]
    if steady is not None:
        pts = nox.points[nox.points["nominal_rpm"] == 1500.0].sort_values("torque_Nm")
        out.append("BM steady state (speed as measured) vs the production points near 1500 rpm:")
        out.append(f"  {'load':>6s} {'rpm':>6s} {'T_prod':>7s} {'T_BM':>7s} {'FQ_prod':>7s} {'FQ_BM':>6s} "
                   f"{'SOI_BM':>6s} {'VGT_BM':>6s} {'NOx_prod':>8s} {'NOx_BM':>7s}")
        for _, p in pts.iterrows():
            fq, soi, vgt = maps.lookup(p["torque_Nm"], p["speed_rpm"])
            r = steady(fq, soi, vgt, p["speed_rpm"])
            out.append(f"  {p['load_ftlbf']:6.0f} {p['speed_rpm']:6.0f} {p['torque_Nm']:7.1f} {r['torque_Nm']:7.1f} "
                       f"{p['fuel_mg']:7.1f} {fq:6.1f} {soi:6.2f} {vgt:6.1f} {p['nox_ppm']:8.0f} {r['nox_ppm']:7.0f}"
                       + ("   (demand beyond the FQ box)" if fq >= maps.box.fuel_mg[1] - 1e-9 else ""))
    return "\n".join(out)


def plant_source_sha256() -> str:
    """sha256 over the plant core's source files (fmus/engine/*.py): which plant the maps fit."""
    h = hashlib.sha256()
    for f in sorted((REPO / "fmus" / "engine").glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim calibrate-benchmark",
                                 description="Regenerate the benchmark ECU maps from the plant's steady state "
                                             "(procedure: see the module docstring of "
                                             "cosim.studies.benchmark_calibration)")
    ap.add_argument("--csv", type=Path, default=DEFAULT_CSV, help="production steady points (CSV)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"maps file (default {DEFAULT_OUT.relative_to(REPO)})")
    ap.add_argument("--low-speed", choices=("extrapolate", "hold"), default="extrapolate",
                    help="NOx target below 1500 rpm (default: extrapolate the CSV's speed trend, capped)")
    ap.add_argument("--soi-min", type=float, default=-10.0, help="most advanced SOI searched [CAD aTDC]")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (one speed each)")
    ap.add_argument("--quick", action="store_true",
                    help="small, fast calibration for tests: speeds 1200 and 1500 rpm only, coarser search grid")
    args = ap.parse_args(argv)
    if not args.csv.is_file():
        print(f"error: production data {args.csv} not found", file=sys.stderr)
        return 2
    from ..common.provenance import git_commit, provenance_command, repo_relative, sha256_file

    s = CalibrationSettings(low_speed=args.low_speed, soi_range_deg=(args.soi_min, 11.0))
    speeds = SPEED_AXIS_RPM
    if args.quick:
        s = replace(s, coarse_soi=5, coarse_vgt=3, coarse_fuel=6, soi_step_min_deg=1.0)
        speeds = (1200.0, 1500.0)
    nox = ProductionNox(args.csv, s.low_speed, s.nox_ceiling_ppm)
    given = sys.argv[2:] if argv is None else list(argv)
    cmd = provenance_command("python -m cosim calibrate-benchmark", given)
    prov = {
        "command": cmd,
        "git_commit": git_commit(),
        "plant": f"fmus.engine.steady_state (noise-free), tol_rel={s.tol_rel:g}",
        "plant_source_sha256": plant_source_sha256(),
        "production_data": {"file": repo_relative(args.csv), "sha256": sha256_file(args.csv)},
        "procedure": (__doc__ or "").strip(),
    }
    t0 = time.perf_counter()
    maps = calibrate(None, nox, speeds=speeds, settings=s, jobs=max(1, args.jobs), provenance=prov)
    wall = time.perf_counter() - t0
    maps.save(args.out)
    checks = SteadyStateTally()
    print(report(maps, nox, checks.counted(plant_steady_state(s.tol_rel))))
    ev = sum(sum(r) for r in maps.calibration["steady_state_at_nodes"]["evaluations"])
    print(f"calibrated {len(maps.speed_rpm)} x {len(maps.torque_demand_Nm)} nodes in {wall:.1f} s "
          f"({ev} refinement evaluations); wrote {repo_relative(args.out, keep_outside=True)}")
    print(convergence_line(maps.calibration["steady_state_convergence"], checks))
    return 0


def convergence_line(conv: dict[str, Any], checks: SteadyStateTally) -> str:
    """How many plant steady states the calibration (``conv``, as stored in the maps) and the
    comparison with the production points (``checks``) evaluated, and how many did not converge."""
    nodes = conv["nodes_not_converged"]
    where = (" at " + ", ".join(f"{n:.0f} rpm/{t:.0f} N*m" for n, t in nodes)) if nodes else ""
    return (f"steady states not converged (fmus.engine.steady_state, max_cycles reached): "
            f"{conv['not_converged']} of {conv['evaluated']} in the calibration, {len(nodes)} of them "
            f"at a calibrated node{where}; {checks.not_converged} of {checks.evaluated} in the comparison "
            "with the production points")

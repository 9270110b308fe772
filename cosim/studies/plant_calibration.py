"""How close the engine plant comes to its calibration targets (and the fit that set them).

``python -m cosim calibration`` (or ``main(argv)``) prints, per quantity, the
target as its source states it, the band the check applies, the model value,
the error and whether the value meets the stated target (``yes``), lies within
the band applied only (``BAND ONLY``: some bands are wider than the stated
target, e.g. NOx "170-350" checked against [130, 350]) or outside it (``NO``);
then the comparison with the production data points of
``cosim/data/engine_nox_production.csv`` at ~1500 rpm (torque vs fuel, NOx);
then how many targets meet the stated target and the band, and how many of the
plant steady states behind the tables did not converge.
``--md PATH`` also writes the tables as Markdown.

The production-like schedule used for the comparison with the data (the real
ECU's SOI/VGT maps are not public) is :func:`production_soi_deg_atdc` and
:func:`production_vgt_pct_open`; it is stated in the output.

``--fit`` re-runs the least-squares fit of the calibrated parameters (marked
``FIT`` in ``fmus/engine/params.py``) and prints the values; they are pasted
into the parameter defaults by hand, so the shipped plant does not depend on
running the fit.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fmus.engine import EngineModel, EngineParams, SteadyStateTally

from ..common.markdown import markdown_table
from ..common.provenance import git_commit, provenance_command
from ..sim.fmu_plant import steady_state  # fmus.engine.steady_state's numbers, on the C plant where built

#: every plant steady state this module evaluates (the CLI prints how many did not converge)
STEADY_STATES = SteadyStateTally()
_steady_state = STEADY_STATES.counted(steady_state)

DATA_CSV = Path(__file__).resolve().parents[1] / "data" / "engine_nox_production.csv"
FT_LBF_TO_NM = 1.3558
SPEED_CAL_RPM = 1500.0


# ----------------------------------------------------------------- schedule
def production_soi_deg_atdc(fuel_mg: float, speed_rpm: float = 1500.0) -> float:
    """Production-like main SOI [CAD aTDC] (a stated assumption; the real ECU maps are not public).

    At 1500 rpm: 0 up to FQ 25 mg, retarded linearly to 4 at 85 mg and above
    (light load advanced, full load retarded to hold NOx and peak pressure);
    0.5 CAD earlier per 100 rpm below 1500 rpm (docs/plant-notes.md and the paper:
    the production calibration advances SOI at lower speed) and 0.6 CAD earlier
    per 100 rpm above (the usual advance with speed, which keeps the phasing as
    the delay in CAD grows; chosen so the 1750-2500 rpm data are matched).
    """
    f = min(max(fuel_mg, 25.0), 85.0)
    return (
        (f - 25.0) * (4.0 / 60.0)
        - 0.005 * max(1500.0 - speed_rpm, 0.0)
        - 0.006 * max(speed_rpm - 1500.0, 0.0)
    )


def production_vgt_pct_open(fuel_mg: float, speed_rpm: float = 1500.0) -> float:
    """Production-like VGT position [% open]: 85 % at light load closing linearly to 75 % at 100 mg."""
    f = min(max(fuel_mg, 0.0), 100.0)
    return 85.0 - 0.10 * f


def production_point(fuel_mg: float, speed_rpm: float, params: EngineParams) -> dict[str, float]:
    """Steady state under the production-like schedule."""
    return _steady_state(
        fuel_mg,
        production_soi_deg_atdc(fuel_mg, speed_rpm),
        production_vgt_pct_open(fuel_mg, speed_rpm),
        speed_rpm,
        params,
    )


# --------------------------------------------------------------------- data
def load_production_data(
    path: Path = DATA_CSV, speed_rpm: float = SPEED_CAL_RPM, tol_rpm: float = 50.0
):
    """Rows of the production CSV within ``tol_rpm`` of ``speed_rpm``: (n, FQ mg, torque N*m, NOx ppm)."""
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            n = float(r["Engine speed [rpm]"])
            if abs(n - speed_rpm) <= tol_rpm:
                rows.append(
                    (
                        n,
                        float(r["mf [mg/stroke]"]),
                        float(r["Load [ft.lb]"]) * FT_LBF_TO_NM,
                        float(r["NOx [ppm]"]),
                    )
                )
    rows.sort(key=lambda t: t[1])
    return rows


# ------------------------------------------------------------------ targets
@dataclass(frozen=True)
class TargetRow:
    """One calibration target: the target as stated, the band applied, model value, error.

    ``target`` is the target as its source states it (docs/plant-notes.md, the CSV fit, the
    paper); ``[lo, hi]`` is the band the check applies. ``stated`` is the stated target as
    a numeric range where it is a range or a bound and differs from the band (e.g. NOx
    "170-350" checked against [130, 350]); ``None`` where the stated target is the band
    itself or an approximate value ("~5.5") whose tolerance is the band.
    """

    quantity: str
    target: str
    lo: float
    hi: float
    model: float
    unit: str
    ref: float
    stated: tuple[float, float] | None = None

    @property
    def error(self) -> float:
        """Model minus reference value (reference = target centre)."""
        return self.model - self.ref

    @property
    def ok(self) -> bool:
        """Within the band applied."""
        return self.lo <= self.model <= self.hi

    @property
    def meets_stated(self) -> bool:
        """Within the band applied and within the stated target."""
        lo, hi = self.stated if self.stated is not None else (self.lo, self.hi)
        return self.ok and lo <= self.model <= hi

    @property
    def band(self) -> str:
        """The band applied, as text."""
        return f"[{self.lo:g}, {self.hi:g}]"

    @property
    def status(self) -> str:
        """``yes`` (stated target met), ``BAND ONLY`` (within the band applied, stated target
        missed) or ``NO`` (outside the band applied)."""
        return "yes" if self.meets_stated else "BAND ONLY" if self.ok else "NO"


def fuel_for_torque(torque_Nm: float, speed_rpm: float, params: EngineParams) -> float:
    """FQ [mg] that gives ``torque_Nm`` under the production schedule (secant on the steady state)."""
    f0, f1 = 10.0, 110.0
    t0 = production_point(f0, speed_rpm, params)["torque_Nm"] - torque_Nm
    t1 = production_point(f1, speed_rpm, params)["torque_Nm"] - torque_Nm
    for _ in range(30):
        if abs(t1 - t0) < 1e-12:
            break
        f2 = f1 - t1 * (f1 - f0) / (t1 - t0)
        f2 = min(max(f2, 1.0), 120.0)
        f0, t0 = f1, t1
        f1 = f2
        t1 = production_point(f1, speed_rpm, params)["torque_Nm"] - torque_Nm
        if abs(t1) < 1e-3:
            break
    return f1


def turbo_lag_cycles(
    params: EngineParams,
    fuel_mg: float = 50.0,
    speed_rpm: float = 1500.0,
    vgt_from: float = 90.0,
    vgt_to: float = 70.0,
) -> float:
    """Cycles until P_man covers 63 % of its change after a VGT step (from a steady state)."""
    soi = production_soi_deg_atdc(fuel_mg, speed_rpm)
    ss0 = _steady_state(fuel_mg, soi, vgt_from, speed_rpm, params)
    ss1 = _steady_state(fuel_mg, soi, vgt_to, speed_rpm, params)
    m = _model_at(params, fuel_mg, soi, vgt_from, speed_rpm)
    p0, p1 = ss0["p_man_kPa"], ss1["p_man_kPa"]
    target = p0 + 0.632 * (p1 - p0)
    prev = m.outputs()["p_man_kPa"]
    for k in range(1, 400):
        p = m.step(fuel_mg, soi, vgt_to, speed_rpm)["p_man_kPa"]
        if (p - target) * (p1 - p0) >= 0.0:
            return k - 1 + (target - prev) / (p - prev) if p != prev else float(k)
        prev = p
    return float("inf")


def _model_at(params: EngineParams, fuel: float, soi: float, vgt: float, n: float) -> EngineModel:
    """A model settled at a steady state (stepped until converged, at most 400 cycles;
    counted in ``STEADY_STATES``, as not converged when it has not settled by then)."""
    m = EngineModel(params)
    STEADY_STATES.evaluated += 1
    for _ in range(400):
        x = m.get_state()["x"]
        m.step(fuel, soi, vgt, n)
        x2 = m.get_state()["x"]
        if all(abs(a - b) <= 1e-8 * abs(b) for a, b in zip(x, x2, strict=True)):
            break
    else:
        STEADY_STATES.not_converged += 1
    return m


@dataclass(frozen=True)
class Target:
    """One row of the target table: the measured quantity (``key`` into the measurements
    of :func:`measure_targets`), its name, the target as stated, the band applied, the unit,
    the reference value and the stated range (see :class:`TargetRow`). ``quantity`` may name
    a data count, ``{pts_<speed>}``, filled in from the measurements."""

    key: str
    quantity: str
    target: str
    lo: float
    hi: float
    unit: str
    ref: float
    stated: tuple[float, float] | None = None


_INF = math.inf
#: The calibration targets (docs/plant-notes.md, the production CSV fit, the paper), 1500 rpm unless stated.
TARGETS: tuple[Target, ...] = (
    # torque along the production schedule: linear fit and RMS error against the CSV
    Target("torque_slope", "torque vs FQ: slope (CSV FQ range 25-102)", "5.06 (CSV fit)", 4.6, 5.5, "N*m/mg", 5.06),
    Target("torque_intercept", "torque vs FQ: intercept", "-36.2 (CSV fit)", -50.0, -22.0, "N*m", -36.2),
    Target("torque_rms", "torque RMS error vs CSV (19 pts)", "<= 15", 0.0, 15.0, "N*m", 0.0),
    # efficiency (docs/plant-notes.md: ~20 % at 68 N*m, 31 % at 170 N*m, 34-37 % at 370 N*m and above)
    Target("bte_68", "BTE at 68 N*m", "~20", 17.0, 23.0, "%", 20.0),
    Target("bte_170", "BTE at 170 N*m", "~31", 28.5, 33.5, "%", 31.0),
    Target("bte_370", "BTE at 370 N*m", "34-37", 33.0, 37.5, "%", 35.5, (34.0, 37.0)),
    Target("bte_450", "BTE at 450 N*m", "34-37", 33.0, 37.5, "%", 35.5, (34.0, 37.0)),
    # NOx along production
    Target("nox_rms", "NOx RMS error vs CSV (19 pts)", "<= 60 (GT-Power: +-18 %)", 0.0, 60.0, "ppm", 0.0),
    Target("nox_rel", "NOx mean abs. rel. error vs CSV", "<= 25", 0.0, 25.0, "%", 0.0),
    Target("nox_min", "NOx min along production", "170-350", 130.0, 350.0, "ppm", 170.0, (170.0, 350.0)),
    Target("nox_max", "NOx max along production", "170-350", 170.0, 390.0, "ppm", 350.0, (170.0, 350.0)),
    # manifold pressure (docs/plant-notes.md: ~1.05-1.3 bar at low fuel, 1.6-2.3 bar at 80 mg) and lambda
    Target("p_man_10", "P_man at FQ 10 mg", "105-130", 100.0, 135.0, "kPa", 115.0, (105.0, 130.0)),
    Target("p_man_20", "P_man at FQ 20 mg", "105-130", 105.0, 135.0, "kPa", 118.0, (105.0, 130.0)),
    Target("p_man_80", "P_man at FQ 80 mg", "160-230", 160.0, 230.0, "kPa", 195.0),
    Target("lambda_10", "lambda at FQ 10 mg", ">= 6", 6.0, 30.0, "-", 6.0, (6.0, _INF)),
    Target("lambda_full", "lambda at full load (FQ 102 mg, 475 N*m)", "~1.4", 1.25, 1.75, "-", 1.4),
    Target("p_cyl_full", "peak cylinder pressure at FQ 102 mg", "<= 180", 90.0, 180.0, "bar", 150.0, (-_INF, 180.0)),
    # sensitivities at mid load, MPC range
    Target("dT_dFQ", "dT/dFQ at 50 mg", "~5.5 (paper ARX)", 4.5, 6.5, "N*m/mg", 5.5),
    Target("dT_dSOI", "dT/dSOI over SOI -2..11 at 50 mg", "~-3 (paper ARX -3.2)", -4.5, -1.5, "N*m/CAD", -3.0),
    Target("nox_per_cad", "NOx change per CAD SOI advance at 50 mg", "~+4", 2.5, 6.0, "%/CAD", 4.0),
    Target("dNOx_dSOI", "dNOx/dSOI over SOI -2..11 at 50 mg", "tens of ppm/CAD (negative)", -60.0, -8.0,
           "ppm/CAD", -20.0, (-100.0, -10.0)),
    # NOx can exceed the 500 ppm constraint inside the MPC box at high load
    Target("nox_box_corner", "NOx at FQ 80, SOI -2, VGT 100 (MPC box corner)", "> 500", 500.0, 3000.0, "ppm", 500.0,
           (500.0, _INF)),
    # VGT: closing raises P_man and lambda, lowers NOx
    Target("vgt_p_man", "P_man rise VGT 100 -> 70 % at 50 mg", "> 0", 5.0, 200.0, "kPa", 20.0, (0.0, _INF)),
    Target("vgt_nox", "NOx change VGT 100 -> 70 % at 50 mg", "< 0", -500.0, -1.0, "ppm", -30.0, (-_INF, 0.0)),
    # validation at other speeds (not used by the fit, except the FMEP speed term)
    Target("val_torque_1750", "validation 1750 rpm: torque RMS error ({pts_1750} pts)", "<= 15", 0.0, 15.0, "N*m", 0.0),
    Target("val_nox_1750", "validation 1750 rpm: NOx mean abs. rel. error", "<= 25", 0.0, 25.0, "%", 0.0),
    Target("val_torque_2000", "validation 2000 rpm: torque RMS error ({pts_2000} pts)", "<= 20", 0.0, 20.0, "N*m", 0.0),
    Target("val_nox_2000", "validation 2000 rpm: NOx mean abs. rel. error", "<= 30", 0.0, 30.0, "%", 0.0),
    Target("val_torque_2250", "validation 2250 rpm: torque RMS error ({pts_2250} pts)", "<= 25", 0.0, 25.0, "N*m", 0.0),
    Target("val_nox_2250", "validation 2250 rpm: NOx mean abs. rel. error", "<= 35", 0.0, 35.0, "%", 0.0),
    Target("val_torque_2500", "validation 2500 rpm: torque RMS error ({pts_2500} pts)", "<= 30", 0.0, 30.0, "N*m", 0.0),
    Target("val_nox_2500", "validation 2500 rpm: NOx mean abs. rel. error", "<= 35", 0.0, 35.0, "%", 0.0),
    Target("turbo_lag", "turbo lag: 63 % of P_man after VGT 90 -> 70 % step", "3-7", 3.0, 7.0, "cycles", 5.0),
)
#: Torques [N*m] of the BTE targets and FQs [mg] of the P_man targets (keys ``bte_<T>``, ``p_man_<FQ>``).
BTE_TORQUES_NM = (68.0, 170.0, 370.0, 450.0)
P_MAN_FUELS_MG = (10.0, 20.0, 80.0)
#: The validation speeds [rpm] (keys ``val_torque_<n>``, ``val_nox_<n>``, ``pts_<n>``).
VALIDATION_SPEEDS_RPM = (1750.0, 2000.0, 2250.0, 2500.0)


def measure_targets(p: EngineParams) -> dict[str, float]:
    """The model's value of every quantity of :data:`TARGETS`, by key (and the data counts
    ``pts_<speed>`` of the validation rows)."""
    n = SPEED_CAL_RPM
    v: dict[str, float] = {}
    data = load_production_data()
    fq = np.array([r[1] for r in data])
    tq = np.array([r[2] for r in data])
    nox = np.array([r[3] for r in data])
    pts = [production_point(f, r[0], p) for f, r in zip(fq, data, strict=True)]
    tq_m = np.array([o["torque_Nm"] for o in pts])
    nox_m = np.array([o["nox_engine_ppm"] for o in pts])
    slope, icpt = np.polyfit(fq, tq_m, 1)
    v["torque_slope"], v["torque_intercept"] = float(slope), float(icpt)
    v["torque_rms"] = float(np.sqrt(np.mean((tq_m - tq) ** 2)))
    for t_ref in BTE_TORQUES_NM:
        v[f"bte_{t_ref:.0f}"] = production_point(fuel_for_torque(t_ref, n, p), n, p)["bte_pct"]
    v["nox_rms"] = float(np.sqrt(np.mean((nox_m - nox) ** 2)))
    v["nox_rel"] = float(np.mean(np.abs(nox_m - nox) / nox) * 100.0)
    sel = (fq >= 24.0) & (fq <= 103.0)
    v["nox_min"], v["nox_max"] = float(nox_m[sel].min()), float(nox_m[sel].max())
    for f in P_MAN_FUELS_MG:
        v[f"p_man_{f:.0f}"] = production_point(f, n, p)["p_man_kPa"]
    v["lambda_10"] = production_point(10.0, n, p)["lambda_air"]
    o = production_point(102.0, n, p)
    v["lambda_full"], v["p_cyl_full"] = o["lambda_air"], o["p_cyl_max_bar"]
    f_mid = 50.0
    vg = production_vgt_pct_open(f_mid)
    a = _steady_state(f_mid - 5, 4.0, vg, n, p)
    b = _steady_state(f_mid + 5, 4.0, vg, n, p)
    v["dT_dFQ"] = (b["torque_Nm"] - a["torque_Nm"]) / 10.0
    s_lo = _steady_state(f_mid, -2.0, vg, n, p)
    s_hi = _steady_state(f_mid, 11.0, vg, n, p)
    v["dT_dSOI"] = (s_hi["torque_Nm"] - s_lo["torque_Nm"]) / 13.0
    soi0 = production_soi_deg_atdc(f_mid)
    s1 = _steady_state(f_mid, soi0 - 2.0, vg, n, p)
    s2 = _steady_state(f_mid, soi0 + 2.0, vg, n, p)
    v["nox_per_cad"] = (math.exp(math.log(s1["nox_engine_ppm"] / s2["nox_engine_ppm"]) / 4.0) - 1.0) * 100.0
    v["dNOx_dSOI"] = (s_hi["nox_engine_ppm"] - s_lo["nox_engine_ppm"]) / 13.0
    v["nox_box_corner"] = _steady_state(80.0, -2.0, 100.0, n, p)["nox_engine_ppm"]
    v100 = _steady_state(f_mid, soi0, 100.0, n, p)
    v70 = _steady_state(f_mid, soi0, 70.0, n, p)
    v["vgt_p_man"] = v70["p_man_kPa"] - v100["p_man_kPa"]
    v["vgt_nox"] = v70["nox_engine_ppm"] - v100["nox_engine_ppm"]
    for n_val in VALIDATION_SPEEDS_RPM:
        d = load_production_data(speed_rpm=n_val, tol_rpm=30.0)
        r = [(t, x, production_point(f, nn, p)) for nn, f, t, x in d]
        key = f"{n_val:.0f}"
        v[f"pts_{key}"] = len(d)
        v[f"val_torque_{key}"] = float(np.sqrt(np.mean([(o["torque_Nm"] - t) ** 2 for t, _, o in r])))
        v[f"val_nox_{key}"] = float(np.mean([abs(o["nox_engine_ppm"] - x) / x for _, x, o in r]) * 100.0)
    v["turbo_lag"] = turbo_lag_cycles(p)
    return v


def evaluate_targets(params: EngineParams | None = None) -> list[TargetRow]:
    """Every calibration target of :data:`TARGETS` with the model's value."""
    v = measure_targets(params if params is not None else EngineParams())
    return [TargetRow(t.quantity.format(**v), t.target, t.lo, t.hi, v[t.key], t.unit, t.ref, t.stated)
            for t in TARGETS]


def data_comparison(
    params: EngineParams | None = None,
) -> list[tuple[float, float, float, float, float, float]]:
    """Per CSV point at ~1500 rpm: (n, FQ, torque data, torque model, NOx data, NOx model)."""
    p = params if params is not None else EngineParams()
    out = []
    for n, f, t, x in load_production_data():
        o = production_point(f, n, p)
        out.append((n, f, t, o["torque_Nm"], x, o["nox_engine_ppm"]))
    return out


# ---------------------------------------------------------------------- fit
FIT_FIELDS: tuple[tuple[str, str, float, float], ...] = (
    ("combustion", "kappa_ig", 0.5, 0.95),
    ("combustion", "fmep_a_bar", 0.0, 2.5),
    ("combustion", "k_phase", 1e-4, 2e-3),
    ("nox", "k_nox", 1e-3, 1e3),
    ("nox", "k_tu", 0.05, 1.2),
    ("nox", "x_no_eq", 3e-3, 0.02),
    ("air", "a_vgt_max_m2", 2e-4, 8e-4),
    ("air", "eta_t_max", 0.4, 0.85),
)


def with_values(params: EngineParams, values: dict[tuple[str, str], float]) -> EngineParams:
    """Copy of ``params`` with nested fields replaced."""
    groups: dict[str, dict[str, float]] = {}
    for (g, f), v in values.items():
        groups.setdefault(g, {})[f] = v
    return replace(params, **{g: replace(getattr(params, g), **kv) for g, kv in groups.items()})


def fit(params: EngineParams | None = None, verbose: bool = True) -> EngineParams:
    """Least-squares fit of FIT_FIELDS (bounded, logistic-mapped) at 1500 rpm.

    Residuals: torque (scale 10 N*m) and NOx (scale 30 ppm) at the 19 CSV
    points under the production-like schedule; P_man at 80 mg -> 195 kPa;
    lambda at 102 mg -> 1.45; NOx +5 %/CAD of SOI advance at 50 mg; dT/dSOI
    -3 N*m/CAD over SOI -2..11 at 50 mg; and a one-sided penalty keeping NOx
    at the MPC-box corner (80 mg, SOI -2, VGT 100 %) above 530 ppm, so that the
    paper's 500 ppm constraint can bind. The FMEP speed term (fmep_d) was set
    afterwards by a one-parameter least-squares fit to the 1750-2500 rpm torques
    with the 1500 rpm FMEP held fixed.
    """
    from scipy.optimize import least_squares

    p0 = params if params is not None else EngineParams()
    data = load_production_data()

    def unpack(z: np.ndarray) -> EngineParams:
        vals = {}
        for zi, (g, f, lo, hi) in zip(z, FIT_FIELDS, strict=True):
            vals[(g, f)] = (
                float(lo + (hi - lo) / (1.0 + math.exp(-zi)))
                if f != "k_nox"
                else float(math.exp(zi))
            )
        return with_values(p0, vals)

    def pack(p: EngineParams) -> np.ndarray:
        z = []
        for g, f, lo, hi in FIT_FIELDS:
            v = getattr(getattr(p, g), f)
            if f == "k_nox":
                z.append(math.log(v))
            else:
                r = min(max((v - lo) / (hi - lo), 1e-4), 1 - 1e-4)
                z.append(math.log(r / (1 - r)))
        return np.array(z)

    def resid(z: np.ndarray) -> np.ndarray:
        p = unpack(z)
        r = []
        for n, f, t, x in data:
            o = production_point(f, n, p)
            r.append((o["torque_Nm"] - t) / 10.0)
            r.append((o["nox_engine_ppm"] - x) / 30.0)
        o = production_point(80.0, SPEED_CAL_RPM, p)
        r.append((o["p_man_kPa"] - 195.0) / 10.0)
        o = production_point(102.0, SPEED_CAL_RPM, p)
        r.append((o["lambda_air"] - 1.45) / 0.05)
        s1 = _steady_state(50.0, 0.0, 80.0, SPEED_CAL_RPM, p)["nox_engine_ppm"]
        s2 = _steady_state(50.0, 4.0, 80.0, SPEED_CAL_RPM, p)["nox_engine_ppm"]
        r.append((math.log(s1 / s2) / 4.0 - math.log(1.05)) / 0.004)
        t1 = _steady_state(50.0, -2.0, 80.0, SPEED_CAL_RPM, p)["torque_Nm"]
        t2 = _steady_state(50.0, 11.0, 80.0, SPEED_CAL_RPM, p)["torque_Nm"]
        r.append(((t2 - t1) / 13.0 + 3.0) / 0.3)
        corner = _steady_state(80.0, -2.0, 100.0, SPEED_CAL_RPM, p)["nox_engine_ppm"]
        r.append(max(0.0, 530.0 - corner) / 5.0)
        return np.array(r)

    sol = least_squares(resid, pack(p0), diff_step=1e-3, max_nfev=60, verbose=2 if verbose else 0)
    p = unpack(sol.x)
    if verbose:
        for g, f, _, _ in FIT_FIELDS:
            print(f"{g}.{f} = {getattr(getattr(p, g), f):.6g}")
    return p


# ---------------------------------------------------------------------- CLI
OK_LEGEND = (
    'ok: "yes" = within the stated target (and the band applied); "BAND ONLY" = within the '
    'band applied but not the stated target; "NO" = outside the band applied. An approximate '
    'target ("~x", a fit value) is judged by its band.'
)


def summary_line(rows: list[TargetRow]) -> str:
    """How many targets lie within the band applied and how many within the stated target."""
    n_band = sum(r.ok for r in rows)
    n_stated = sum(r.meets_stated for r in rows)
    only = [f"{r.quantity} {r.model:.4g} {r.unit} against {r.target}" for r in rows
            if r.ok and not r.meets_stated]
    return (f"{n_band}/{len(rows)} targets within the band applied, {n_stated}/{len(rows)} within "
            f"the stated target" + (f" (within the band only: {'; '.join(only)})" if only else "") + ".")


def convergence_line(tally: SteadyStateTally) -> str:
    """How many of the plant steady states behind the tables did not converge."""
    return (f"Steady states not converged (max_cycles reached): {tally.not_converged} of "
            f"{tally.evaluated} evaluated (fmus.engine.steady_state and the settled start of the "
            "turbo-lag step).")


def format_tables(rows: list[TargetRow], comp: list[tuple], md: bool,
                  tally: SteadyStateTally | None = None) -> str:
    """Text or Markdown tables of targets and data comparison; ``tally``: the steady states
    behind them (their convergence count is printed)."""
    lines: list[str] = []
    sched = (
        "Production-like schedule (assumed, stated): SOI = 0 CAD aTDC up to FQ 25 mg, retarded "
        "linearly to 4 CAD aTDC at 85 mg (at 1500 rpm; 0.5 CAD earlier per 100 rpm below 1500, "
        "0.6 CAD earlier per 100 rpm above), VGT = 85 - 0.10*FQ % open."
    )
    if md:
        lines += [
            "# Plant calibration",
            "",
            sched,
            "",
            *markdown_table(
                ["quantity", "target", "band applied", "model", "error", "unit", "ok"],
                [[r.quantity, r.target, r.band, f"{r.model:.4g}", f"{r.error:+.3g}", r.unit,
                  f"**{r.status}**" if r.status != "yes" else r.status] for r in rows],
            ),
        ]
        lines += [
            "",
            OK_LEGEND,
            "",
            "## Production data at ~1500 rpm (cosim/data/engine_nox_production.csv)",
            "",
            *markdown_table(
                ["n [rpm]", "FQ [mg]", "torque data [N*m]", "torque model", "error", "NOx data [ppm]", "NOx model",
                 "error [%]"],
                [[f"{n:.0f}", f"{f:.1f}", f"{t:.1f}", f"{tm:.1f}", f"{tm - t:+.1f}", f"{x:.0f}", f"{xm:.0f}",
                  f"{100 * (xm - x) / x:+.1f}"] for n, f, t, tm, x, xm in comp],
            ),
        ]
    else:
        lines += [
            sched,
            "",
            f"{'quantity':52s} {'target':>26s} {'band applied':>14s} {'model':>9s} {'error':>9s} {'unit':>9s}  ok",
        ]
        for r in rows:
            lines.append(
                f"{r.quantity:52s} {r.target:>26s} {r.band:>14s} {r.model:9.4g} {r.error:+9.3g} "
                f"{r.unit:>9s}  {r.status}"
            )
        lines += [
            OK_LEGEND,
            "",
            "Production data at ~1500 rpm:",
            f"{'n':>6s} {'FQ':>6s} {'T data':>8s} {'T model':>8s} {'err':>7s} "
            f"{'NOx data':>9s} {'NOx mod':>8s} {'err%':>7s}",
        ]
        for n, f, t, tm, x, xm in comp:
            lines.append(
                f"{n:6.0f} {f:6.1f} {t:8.1f} {tm:8.1f} {tm - t:+7.1f} {x:9.0f} {xm:8.0f} {100 * (xm - x) / x:+7.1f}"
            )
    lines += ["", f"{summary_line(rows)} git {git_commit()}."]
    if tally is not None:
        lines.append(convergence_line(tally))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Print the calibration table; ``--md PATH`` writes it as Markdown; ``--fit`` refits."""
    ap = argparse.ArgumentParser(prog="cosim calibration", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--md", type=Path, default=None, help="also write the tables as Markdown to PATH"
    )
    ap.add_argument(
        "--fit", action="store_true", help="re-run the parameter fit and print the values"
    )
    a = ap.parse_args(argv)
    params = EngineParams()
    if a.fit:
        params = fit(params)
    before = (STEADY_STATES.evaluated, STEADY_STATES.not_converged)
    rows = evaluate_targets(params)
    comp = data_comparison(params)
    tally = SteadyStateTally()
    tally.evaluated = STEADY_STATES.evaluated - before[0]
    tally.not_converged = STEADY_STATES.not_converged - before[1]
    sys.stdout.write(format_tables(rows, comp, md=False, tally=tally))
    if a.md is not None:
        a.md.parent.mkdir(parents=True, exist_ok=True)
        given = sys.argv[1:] if argv is None else list(argv)
        a.md.write_text(
            format_tables(rows, comp, md=True, tally=tally)
            + f"\nCommand: {provenance_command('python -m cosim calibration', given)}\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

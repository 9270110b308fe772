"""Steady-state maps of the engine plant: torque, NOx, P_man, BSFC over FQ x SOI.

``python -m cosim maps [--out results/plant_maps]`` (or ``main(argv)``) evaluates
``fmus.engine.steady_state`` on a grid of fuel quantity x start of injection at a
few VGT positions and engine speeds (default 1200 and 1500 rpm), and writes

* ``plant_maps.csv``: one row per operating point with every plant output,
* ``plant_maps_<speed>rpm.png``: contour maps (rows: torque, NOx, P_man, BSFC;
  columns: VGT positions),
* ``soi_sweeps.csv`` / ``soi_sweeps.md`` / ``soi_sweeps.png`` (skip with ``--no-sweeps``):
  SOI sweeps (-20..+8 CAD aTDC) at VGT 90 % open for FQ 25/40/55/70 mg at 1200/1500/2000 rpm
  (:func:`soi_sweep`): the SOI of maximum brake torque (MBT), the CA50 there, and the torque
  at SOI -14 and 0 against the MBT torque; the figure plots torque vs SOI and vs CA50,
* ``plant_maps_provenance.json``: command, git commit, grid, parameters.

The maps serve users and the calibration of the production-like benchmark.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmus.engine import PLANT_OUTPUTS, EngineParams

from ..common.markdown import markdown_table
from ..common.provenance import git_commit, provenance_command
from ..sim.fmu_plant import steady_state  # fmus.engine.steady_state's numbers, on the C plant where built

MAP_QUANTITIES: tuple[tuple[str, str], ...] = (
    ("torque_Nm", "Torque [N·m]"),
    ("nox_engine_ppm", "Engine-out NOx [ppm]"),
    ("p_man_kPa", "P_man [kPa]"),
    ("bsfc_g_kWh", "BSFC [g/kWh]"),
)


def comma_floats(s: str) -> list[float]:
    """Comma-separated numbers ("1200,1500") as floats: the commands' argparse type."""
    return [float(x) for x in s.split(",") if x.strip()]


_floats = comma_floats


def compute_maps(
    speeds_rpm: list[float],
    vgts_pct: list[float],
    fuels_mg: list[float],
    sois_deg: list[float],
    params: EngineParams | None = None,
) -> list[dict[str, float]]:
    """Steady-state outputs on the full grid, as rows (inputs + PLANT_OUTPUTS)."""
    p = params if params is not None else EngineParams()
    rows = []
    for n in speeds_rpm:
        for v in vgts_pct:
            for f in fuels_mg:
                for s in sois_deg:
                    o = steady_state(f, s, v, n, p)
                    rows.append(
                        {"speed_rpm": n, "vgt_pct_open": v, "fuel_mg": f, "soi_deg_atdc": s, **o}
                    )
    return rows


def write_csv(rows: list[dict[str, float]], path: Path) -> None:
    """CSV with inputs then every plant output (units in the column names)."""
    cols = ["speed_rpm", "vgt_pct_open", "fuel_mg", "soi_deg_atdc", *PLANT_OUTPUTS]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([f"{r[c]:.6g}" for c in cols])


def plot_maps(rows: list[dict[str, float]], speed_rpm: float, path: Path) -> None:
    """Contour maps over FQ x SOI for one speed; one column per VGT position."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["speed_rpm"] == speed_rpm]
    vgts = sorted({r["vgt_pct_open"] for r in sel})
    fuels = sorted({r["fuel_mg"] for r in sel})
    sois = sorted({r["soi_deg_atdc"] for r in sel})
    fig, axes = plt.subplots(
        len(MAP_QUANTITIES),
        len(vgts),
        figsize=(3.6 * len(vgts), 2.9 * len(MAP_QUANTITIES)),
        squeeze=False,
        constrained_layout=True,
    )
    for j, v in enumerate(vgts):
        z = {
            q: np.array(
                [
                    [
                        next(
                            r[q]
                            for r in sel
                            if r["vgt_pct_open"] == v
                            and r["fuel_mg"] == f
                            and r["soi_deg_atdc"] == s
                        )
                        for f in fuels
                    ]
                    for s in sois
                ]
            )
            for q, _ in MAP_QUANTITIES
        }
        for i, (q, label) in enumerate(MAP_QUANTITIES):
            ax = axes[i][j]
            zz = z[q]
            if q == "bsfc_g_kWh":
                zz = np.where(zz > 0.0, np.minimum(zz, 600.0), np.nan)
            cs = ax.contourf(fuels, sois, zz, levels=14, cmap="viridis")
            cl = ax.contour(fuels, sois, zz, levels=7, colors="k", linewidths=0.5)
            ax.clabel(cl, fontsize=6, fmt="%.0f")
            fig.colorbar(cs, ax=ax, shrink=0.9)
            ax.set_title(f"{label}, VGT {v:.0f} % open", fontsize=8)
            ax.set_xlabel("FQ [mg/cyl/cycle]", fontsize=8)
            ax.set_ylabel("SOI [CAD aTDC]", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(f"Engine plant steady-state maps, {speed_rpm:.0f} rpm", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ SOI sweeps
#: the SOI sweeps: FQ x speed at VGT 90 % open, SOI -20..+8 CAD aTDC in 1-CAD steps
SWEEP_FUELS_MG: tuple[float, ...] = (25.0, 40.0, 55.0, 70.0)
SWEEP_SPEEDS_RPM: tuple[float, ...] = (1200.0, 1500.0, 2000.0)
SWEEP_VGT_PCT_OPEN = 90.0
SWEEP_SOIS_DEG: tuple[float, ...] = tuple(float(s) for s in np.arange(-20.0, 8.1, 1.0))
#: SOI at which the advanced side of the torque curve is read (the phasing table)
SWEEP_SOI_ADVANCED_DEG = -14.0


@dataclass(frozen=True)
class SoiSweep:
    """Steady-state torque, CA50 and NOx along an SOI sweep at fixed FQ, speed and VGT.

    ``soi_mbt_deg`` is the SOI of maximum brake torque (MBT), refined between grid points by a
    parabola through the best grid point and its neighbours; ``ca50_mbt_deg`` the CA50
    interpolated at it and ``torque_mbt_Nm`` the parabola's peak. ``peak_on_edge`` is True
    when the best grid point is the first or last of the sweep (the MBT lies outside it).
    """

    fuel_mg: float
    speed_rpm: float
    vgt_pct_open: float
    soi_deg: tuple[float, ...]
    torque_Nm: tuple[float, ...]
    ca50_deg: tuple[float, ...]
    nox_ppm: tuple[float, ...]
    soi_mbt_deg: float
    ca50_mbt_deg: float
    torque_mbt_Nm: float
    peak_on_edge: bool

    def torque_at(self, soi_deg: float) -> float:
        """Torque [N*m] at ``soi_deg`` (linear interpolation on the sweep)."""
        return float(np.interp(soi_deg, self.soi_deg, self.torque_Nm))

    def row(self, soi_advanced_deg: float = SWEEP_SOI_ADVANCED_DEG) -> dict[str, float]:
        """The sweep as one table row (MBT SOI, CA50 and torque; torque at the advanced SOI vs MBT)."""
        return {
            "speed_rpm": self.speed_rpm,
            "fuel_mg": self.fuel_mg,
            "vgt_pct_open": self.vgt_pct_open,
            "soi_mbt_deg_atdc": self.soi_mbt_deg,
            "ca50_mbt_deg_atdc": self.ca50_mbt_deg,
            "torque_mbt_Nm": self.torque_mbt_Nm,
            "soi_advanced_deg_atdc": soi_advanced_deg,
            "torque_advanced_minus_mbt_Nm": self.torque_at(soi_advanced_deg) - self.torque_mbt_Nm,
            "torque_soi0_minus_mbt_Nm": self.torque_at(0.0) - self.torque_mbt_Nm,
        }


def soi_sweep(
    fuel_mg: float,
    speed_rpm: float,
    vgt_pct_open: float = SWEEP_VGT_PCT_OPEN,
    sois_deg: tuple[float, ...] | list[float] = SWEEP_SOIS_DEG,
    params: EngineParams | None = None,
) -> SoiSweep:
    """Sweep SOI at fixed FQ, speed and VGT on the steady-state plant and locate the MBT."""
    p = params if params is not None else EngineParams()
    sois = tuple(float(s) for s in sois_deg)
    if len(sois) < 3 or any(b <= a for a, b in zip(sois, sois[1:], strict=False)):
        raise ValueError("sois_deg must be at least 3 increasing values")
    outs = [steady_state(fuel_mg, s, vgt_pct_open, speed_rpm, p) for s in sois]
    tq = np.array([o["torque_Nm"] for o in outs])
    ca = np.array([o["ca50_deg_atdc"] for o in outs])
    i = int(np.argmax(tq))
    edge = i in (0, len(sois) - 1)
    soi_mbt, tq_mbt = sois[i], float(tq[i])
    if not edge:
        x0, x1, x2 = sois[i - 1], sois[i], sois[i + 1]
        y0, y1, y2 = tq[i - 1], tq[i], tq[i + 1]
        a, b, _ = np.polyfit([x0, x1, x2], [y0, y1, y2], 2)
        if a < 0.0:
            soi_mbt = float(min(max(-b / (2.0 * a), x0), x2))
            tq_mbt = float(np.polyval(np.polyfit([x0, x1, x2], [y0, y1, y2], 2), soi_mbt))
    return SoiSweep(
        fuel_mg=float(fuel_mg),
        speed_rpm=float(speed_rpm),
        vgt_pct_open=float(vgt_pct_open),
        soi_deg=sois,
        torque_Nm=tuple(float(v) for v in tq),
        ca50_deg=tuple(float(v) for v in ca),
        nox_ppm=tuple(float(o["nox_engine_ppm"]) for o in outs),
        soi_mbt_deg=float(soi_mbt),
        ca50_mbt_deg=float(np.interp(soi_mbt, sois, ca)),
        torque_mbt_Nm=tq_mbt,
        peak_on_edge=edge,
    )


def soi_sweeps(
    speeds_rpm: tuple[float, ...] | list[float] = SWEEP_SPEEDS_RPM,
    fuels_mg: tuple[float, ...] | list[float] = SWEEP_FUELS_MG,
    vgt_pct_open: float = SWEEP_VGT_PCT_OPEN,
    sois_deg: tuple[float, ...] | list[float] = SWEEP_SOIS_DEG,
    params: EngineParams | None = None,
) -> list[SoiSweep]:
    """:func:`soi_sweep` for every speed x FQ."""
    return [soi_sweep(f, n, vgt_pct_open, sois_deg, params) for n in speeds_rpm for f in fuels_mg]


def format_sweep_table(sweeps: list[SoiSweep], md: bool = True) -> str:
    """The MBT table of the sweeps (Markdown, or plain text with ``md=False``)."""
    head = ["speed [rpm]", "FQ [mg]", "torque peak at SOI [CAD aTDC]", "CA50 at the peak [CAD aTDC]",
            "peak torque [N*m]", "torque at SOI -14 vs the peak [N*m]", "torque at SOI 0 vs the peak [N*m]"]
    rows = []
    for s in sweeps:
        r = s.row()
        edge = " (edge)" if s.peak_on_edge else ""
        cells = (
            f"{s.speed_rpm:.0f}",
            f"{s.fuel_mg:.0f}",
            f"{r['soi_mbt_deg_atdc']:+.1f}{edge}",
            f"{r['ca50_mbt_deg_atdc']:.1f}",
            f"{r['torque_mbt_Nm']:.1f}",
            f"{r['torque_advanced_minus_mbt_Nm']:+.1f}",
            f"{r['torque_soi0_minus_mbt_Nm']:+.1f}",
        )
        rows.append(cells)
    if md:
        return "\n".join(markdown_table(head, rows)) + "\n"
    cols = ("speed rpm", "FQ mg", "SOI_MBT", "CA50_MBT", "T_MBT N*m", "T(-14)-T_MBT", "T(0)-T_MBT")
    return "\n".join("  ".join(f"{c:>14s}" for c in line) for line in [cols, *rows]) + "\n"


def write_sweeps_csv(sweeps: list[SoiSweep], path: Path) -> None:
    """Every sweep point: speed, FQ, VGT, SOI, torque, CA50, NOx (units in the column names)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["speed_rpm", "fuel_mg", "vgt_pct_open", "soi_deg_atdc", "torque_Nm",
                    "ca50_deg_atdc", "nox_engine_ppm"])
        for s in sweeps:
            for soi, t, c, x in zip(s.soi_deg, s.torque_Nm, s.ca50_deg, s.nox_ppm, strict=True):
                w.writerow([f"{v:.6g}" for v in (s.speed_rpm, s.fuel_mg, s.vgt_pct_open, soi, t, c, x)])


def plot_sweeps(sweeps: list[SoiSweep], path: Path) -> None:
    """Torque minus its MBT value vs SOI (top) and vs CA50 (bottom), one column per speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted({s.speed_rpm for s in sweeps})
    fig, axes = plt.subplots(2, len(speeds), figsize=(4.0 * len(speeds), 6.4), squeeze=False,
                             constrained_layout=True)
    for j, n in enumerate(speeds):
        for s in (s for s in sweeps if s.speed_rpm == n):
            dt = np.array(s.torque_Nm) - s.torque_mbt_Nm
            (ln,) = axes[0][j].plot(s.soi_deg, dt, label=f"{s.fuel_mg:.0f} mg")
            axes[0][j].plot([s.soi_mbt_deg], [0.0], "o", color=ln.get_color())
            axes[1][j].plot(s.ca50_deg, dt, color=ln.get_color(), label=f"{s.fuel_mg:.0f} mg")
            axes[1][j].plot([s.ca50_mbt_deg], [0.0], "o", color=ln.get_color())
        axes[1][j].axvspan(6.0, 9.0, color="0.85", zorder=0, label="CA50 6-9 CAD aTDC")
        axes[0][j].set_title(f"{n:.0f} rpm, VGT {sweeps[0].vgt_pct_open:.0f} % open", fontsize=9)
        axes[0][j].set_xlabel("SOI [CAD aTDC]", fontsize=8)
        axes[1][j].set_xlabel("CA50 [CAD aTDC]", fontsize=8)
        axes[1][j].set_xlim(0.0, 30.0)
        for ax in (axes[0][j], axes[1][j]):
            ax.set_ylabel("torque - MBT torque [N*m]", fontsize=8)
            ax.set_ylim(-25.0, 2.0)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
        axes[1][j].legend(fontsize=7)
    fig.suptitle("Engine plant SOI sweeps (dots: maximum brake torque)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Write the steady-state maps (CSV + PNG + provenance) into ``--out``."""
    ap = argparse.ArgumentParser(prog="cosim maps", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/plant_maps"),
                    help="output folder (default results/plant_maps, relative to the working directory)")
    ap.add_argument("--speeds", type=_floats, default=[1200.0, 1500.0], help="rpm, comma-separated")
    ap.add_argument(
        "--vgt", type=_floats, default=[70.0, 85.0, 100.0], help="%% open, comma-separated"
    )
    ap.add_argument(
        "--fuel",
        type=_floats,
        default=list(np.arange(10.0, 90.1, 10.0)),
        help="mg/cyl/cycle, comma-separated",
    )
    ap.add_argument(
        "--soi",
        type=_floats,
        default=list(np.arange(-4.0, 12.1, 2.0)),
        help="CAD aTDC, comma-separated",
    )
    ap.add_argument("--no-png", action="store_true", help="write only the CSVs (and the sweep table)")
    ap.add_argument(
        "--no-sweeps", action="store_true", help="skip the SOI sweeps (MBT table, soi_sweeps.*)"
    )
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    params = EngineParams()
    rows = compute_maps(a.speeds, a.vgt, a.fuel, a.soi, params)
    csv_path = a.out / "plant_maps.csv"
    write_csv(rows, csv_path)
    written = [csv_path]
    if not a.no_png:
        for n in a.speeds:
            png = a.out / f"plant_maps_{n:.0f}rpm.png"
            plot_maps(rows, n, png)
            written.append(png)
    sweeps: list[SoiSweep] = []
    if not a.no_sweeps:
        sweeps = soi_sweeps(params=params)
        sweep_csv = a.out / "soi_sweeps.csv"
        write_sweeps_csv(sweeps, sweep_csv)
        sweep_md = a.out / "soi_sweeps.md"
        sweep_md.write_text(
            f"# SOI sweeps, VGT {SWEEP_VGT_PCT_OPEN:.0f} % open (git {git_commit()})\n\n"
            + format_sweep_table(sweeps)
        )
        written += [sweep_csv, sweep_md]
        if not a.no_png:
            sweep_png = a.out / "soi_sweeps.png"
            plot_sweeps(sweeps, sweep_png)
            written.append(sweep_png)
    prov = {
        "command": provenance_command("python -m cosim maps", sys.argv[1:] if argv is None else argv),
        "git_commit": git_commit(),
        "generator": "cosim/studies/plant_maps.py (fmus.engine.steady_state, noise off)",
        "grid": {
            "speed_rpm": a.speeds,
            "vgt_pct_open": a.vgt,
            "fuel_mg": a.fuel,
            "soi_deg_atdc": a.soi,
        },
        "soi_sweeps": None
        if a.no_sweeps
        else {
            "speed_rpm": list(SWEEP_SPEEDS_RPM),
            "fuel_mg": list(SWEEP_FUELS_MG),
            "vgt_pct_open": SWEEP_VGT_PCT_OPEN,
            "soi_deg_atdc": list(SWEEP_SOIS_DEG),
        },
        "seed": None,
        "params": dataclasses.asdict(params),
    }
    prov_path = a.out / "plant_maps_provenance.json"
    prov_path.write_text(json.dumps(prov, indent=1, default=str))
    written.append(prov_path)
    if sweeps:
        print(format_sweep_table(sweeps, md=False))
    print(f"{len(rows)} operating points in {time.perf_counter() - t0:.1f} s:")
    for w in written:
        print(f"  {w}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

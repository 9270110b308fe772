"""The benchmark ECU's calibration data: lookup maps, smoke limiter, rate limits, command box.

Everything here is plain data that round-trips through JSON
(``controllers_fmu/artifacts/benchmark_maps.json``, written by
``python -m cosim calibrate-benchmark``). No FMI, no plant, no plotting.

Map layout
----------
Three tables over the same two axes, *torque demand* [N*m] x *engine speed*
[rpm]: ``fuel_mg`` (FQ), ``soi_deg_atdc`` (SOI) and ``vgt_pct_open`` (VGT).
``tables[name][i][j]`` is the value at ``speed_rpm[i]`` and
``torque_demand_Nm[j]``. Between the nodes the value is bilinear in
(torque, speed); outside the axes the query is clamped to the edge (a
production ECU map never extrapolates).

Smoke limiter (speed-density air estimate)
------------------------------------------
The fresh-air mass per cylinder and cycle is estimated from the measured
intake-manifold pressure by the speed-density relation (Heywood 1988,
eq. 2.39 rearranged; Guzzella & Onder, *Introduction to Modeling and Control
of IC Engine Systems*, 2nd ed., eq. 2.20):

    m_air = eta_vol(n) * p_man * V_d,cyl / (R_air * T_man)

with the ECU's own volumetric-efficiency curve eta_vol(n) (linear
interpolation over ``ve_speed_rpm``, clamped) and an assumed charge
temperature T_man (our controller interface carries no manifold-temperature
sensor). The fuel is then limited to the amount that keeps the
air-fuel equivalence ratio at or above lambda_min:

    FQ <= FQ_smoke = m_air / (lambda_min * AFR_st)

(Bosch, *Diesel-Engine Management*, 4th ed., "smoke limit" / full-load
fuel limitation by boost pressure; the same form as the "LDA" boost-pressure
dependent full-load stop of mechanical pumps).
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fmu_common.signals import CONSTRAINTS, CONTROLLER_OUTPUTS

#: Names of the three maps, in Command order: the actuator commands.
MAP_NAMES: tuple[str, ...] = CONTROLLER_OUTPUTS
#: Format tag written into (and required in) every maps file.
FORMAT = "benchmark_maps/1"
#: Units of the map data, written into the file.
UNITS: dict[str, str] = {
    "torque_demand_Nm": "N*m",
    "speed_rpm": "rpm",
    "fuel_mg": "mg/cyl/cycle",
    "soi_deg_atdc": "CAD aTDC",
    "vgt_pct_open": "% open",
}


def _f(default: Any, unit: str, source: str) -> Any:
    return field(default=default, metadata={"unit": unit, "source": source})


def _check_axis(name: str, axis: tuple[float, ...]) -> None:
    if len(axis) < 2:
        raise ValueError(f"axis {name} needs at least 2 breakpoints, got {len(axis)}")
    if not all(math.isfinite(v) for v in axis):
        raise ValueError(f"axis {name} has non-finite breakpoints: {axis}")
    if any(b <= a for a, b in zip(axis, axis[1:], strict=False)):
        raise ValueError(f"axis {name} must be strictly increasing: {axis}")


@dataclass(frozen=True)
class SmokeLimiter:
    """Fuel limit from the speed-density air estimate (see the module docstring)."""

    lambda_min: float = _f(1.20, "-", "ASSUMED production-typical full-load smoke limit "
                           "(Bosch Diesel-Engine Management: lambda 1.1-1.3 at full load)")
    afr_stoich: float = _f(14.57, "kg air/kg fuel", "Wahlstrom & Eriksson 2011 (diesel AFR_st)")
    t_man_K: float = _f(315.0, "K", "ASSUMED intercooled charge temperature (no IMT sensor in the interface)")
    r_air_J_kgK: float = _f(287.0, "J/(kg*K)", "Heywood 1988 (dry air)")
    v_d_cyl_m3: float = _f(math.pi / 4 * 0.102**2 * 0.138, "m^3",
                           "Cummins QSB4.5 data sheet (bore 102 mm, stroke 138 mm)")
    ve_speed_rpm: tuple[float, ...] = _f((1000.0, 2500.0), "rpm", "breakpoints of the VE curve")
    ve: tuple[float, ...] = _f((0.90, 0.90), "-", "volumetric efficiency referred to t_man_K; "
                               "the calibration fits it on the plant's steady state")
    enabled: bool = _f(True, "-", "switch")

    def __post_init__(self) -> None:
        object.__setattr__(self, "ve_speed_rpm", tuple(float(v) for v in self.ve_speed_rpm))
        object.__setattr__(self, "ve", tuple(float(v) for v in self.ve))
        for name in ("lambda_min", "afr_stoich", "t_man_K", "r_air_J_kgK", "v_d_cyl_m3"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SmokeLimiter.{name} must be finite and > 0, got {v!r}")
        _check_axis("ve_speed_rpm", self.ve_speed_rpm)
        if len(self.ve) != len(self.ve_speed_rpm):
            raise ValueError("SmokeLimiter.ve must have one value per ve_speed_rpm breakpoint")
        if not all(math.isfinite(v) and 0.1 < v < 2.0 for v in self.ve):
            raise ValueError(f"SmokeLimiter.ve values must lie in (0.1, 2.0), got {self.ve}")

    def volumetric_efficiency(self, speed_rpm: float) -> float:
        """eta_vol(n), linear between breakpoints, clamped at the ends."""
        return interp1(self.ve_speed_rpm, self.ve, speed_rpm)

    def air_mg(self, p_man_kPa: float, speed_rpm: float) -> float:
        """Speed-density fresh-air mass per cylinder and cycle [mg]."""
        rho = p_man_kPa * 1e3 / (self.r_air_J_kgK * self.t_man_K)  # kg/m^3
        return self.volumetric_efficiency(speed_rpm) * rho * self.v_d_cyl_m3 * 1e6

    def fuel_max_mg(self, p_man_kPa: float, speed_rpm: float) -> float:
        """Largest FQ [mg/cyl/cycle] the smoke limit allows at this p_man and speed."""
        return self.air_mg(p_man_kPa, speed_rpm) / (self.lambda_min * self.afr_stoich)


@dataclass(frozen=True)
class RateLimits:
    """Largest change of each command from one engine cycle to the next (symmetric)."""

    fuel_mg_per_cycle: float = _f(6.0, "mg/cyl/cycle per cycle", "ASSUMED production torque-ramp "
                                  "(driveability) limit: ~30 N*m per cycle, 0->300 N*m in ~0.8 s at 1500 rpm")
    soi_deg_per_cycle: float = _f(1.0, "CAD per cycle", "ASSUMED (timing slew limit against "
                                  "combustion-noise steps)")
    vgt_pct_per_cycle: float = _f(5.0, "% per cycle", "ASSUMED (vane command slew limit)")
    enabled: bool = _f(True, "-", "switch")

    def __post_init__(self) -> None:
        for name in ("fuel_mg_per_cycle", "soi_deg_per_cycle", "vgt_pct_per_cycle"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RateLimits.{name} must be finite and > 0, got {v!r}")

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.fuel_mg_per_cycle, self.soi_deg_per_cycle, self.vgt_pct_per_cycle)


@dataclass(frozen=True)
class CommandBox:
    """The box every command is clipped into (last step of the ECU).

    Default: the paper's constraint table (``fmu_common.signals.CONSTRAINTS``). The
    calibration writes its own search box into the maps file (the shipped maps:
    SOI widened to -10 CAD aTDC; see ``ecu.py`` for why).
    """

    fuel_mg: tuple[float, float] = _f(CONSTRAINTS["fuel_mg"], "mg/cyl/cycle", "paper, Table 'Constraint Values'")
    soi_deg_atdc: tuple[float, float] = _f(CONSTRAINTS["soi_deg_atdc"], "CAD aTDC", "paper, Table 'Constraint Values'")
    vgt_pct_open: tuple[float, float] = _f(CONSTRAINTS["vgt_pct_open"], "% open", "paper, Table 'Constraint Values'")

    def __post_init__(self) -> None:
        for name in MAP_NAMES:
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"CommandBox.{name} must be a finite (lo < hi) pair, got {(lo, hi)}")
            object.__setattr__(self, name, (lo, hi))

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        return (self.fuel_mg, self.soi_deg_atdc, self.vgt_pct_open)


# ----------------------------------------------------------------------------- interpolation
def _locate(axis: tuple[float, ...], x: float) -> tuple[int, float]:
    """Interval index i and weight w in [0, 1] so that x ~ axis[i] + w (axis[i+1] - axis[i]),
    clamped to the axis ends."""
    if x <= axis[0]:
        return 0, 0.0
    if x >= axis[-1]:
        return len(axis) - 2, 1.0
    i = bisect.bisect_right(axis, x) - 1
    return i, (x - axis[i]) / (axis[i + 1] - axis[i])


def interp1(axis: tuple[float, ...], values: tuple[float, ...], x: float) -> float:
    """Piecewise-linear interpolation, clamped at the ends."""
    i, w = _locate(axis, x)
    return values[i] + w * (values[i + 1] - values[i])


def bilinear(row_axis: tuple[float, ...], col_axis: tuple[float, ...],
             table: tuple[tuple[float, ...], ...], row: float, col: float) -> float:
    """Bilinear interpolation of ``table[i][j]`` at (row, col), clamped at the grid edges.

    Exact at the nodes; on each cell it is
    f = (1-a)(1-b) f00 + (1-a) b f01 + a (1-b) f10 + a b f11
    with a, b the fractional positions along the row and column axes.
    """
    i, a = _locate(row_axis, row)
    j, b = _locate(col_axis, col)
    r0, r1 = table[i], table[i + 1]
    return ((1 - a) * ((1 - b) * r0[j] + b * r0[j + 1])
            + a * ((1 - b) * r1[j] + b * r1[j + 1]))


# ----------------------------------------------------------------------------- the maps
@dataclass(frozen=True)
class BenchmarkMaps:
    """All calibration data of the benchmark ECU (see the module docstring for the layout)."""

    torque_demand_Nm: tuple[float, ...]
    speed_rpm: tuple[float, ...]
    fuel_mg: tuple[tuple[float, ...], ...]
    soi_deg_atdc: tuple[tuple[float, ...], ...]
    vgt_pct_open: tuple[tuple[float, ...], ...]
    smoke: SmokeLimiter = field(default_factory=SmokeLimiter)
    rate: RateLimits = field(default_factory=RateLimits)
    box: CommandBox = field(default_factory=CommandBox)
    #: command, git commit, procedure, inputs (no dates, so rebuilds are reproducible)
    provenance: dict[str, Any] = field(default_factory=dict)
    #: the calibration's own steady-state results per node (plain data, for reports and tests)
    calibration: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t_ax = tuple(float(v) for v in self.torque_demand_Nm)
        n_ax = tuple(float(v) for v in self.speed_rpm)
        _check_axis("torque_demand_Nm", t_ax)
        _check_axis("speed_rpm", n_ax)
        object.__setattr__(self, "torque_demand_Nm", t_ax)
        object.__setattr__(self, "speed_rpm", n_ax)
        for name in MAP_NAMES:
            tab = tuple(tuple(float(v) for v in row) for row in getattr(self, name))
            if len(tab) != len(n_ax) or any(len(r) != len(t_ax) for r in tab):
                raise ValueError(f"table {name} must be {len(n_ax)} (speed) x {len(t_ax)} (torque), "
                                 f"got {len(tab)} x {[len(r) for r in tab]}")
            if not all(math.isfinite(v) for r in tab for v in r):
                raise ValueError(f"table {name} has non-finite entries")
            object.__setattr__(self, name, tab)

    def lookup(self, torque_demand_Nm: float, speed_rpm: float) -> tuple[float, float, float]:
        """(FQ, SOI, VGT) from the maps, bilinear, clamped at the grid edges."""
        i, a = _locate(self.speed_rpm, speed_rpm)  # the same cell and weights for all three maps
        j, b = _locate(self.torque_demand_Nm, torque_demand_Nm)
        w00, w01, w10, w11 = (1 - a) * (1 - b), (1 - a) * b, a * (1 - b), a * b
        out = []
        for tab in (self.fuel_mg, self.soi_deg_atdc, self.vgt_pct_open):
            r0, r1 = tab[i], tab[i + 1]
            out.append(w00 * r0[j] + w01 * r0[j + 1] + w10 * r1[j] + w11 * r1[j + 1])
        return out[0], out[1], out[2]

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "description": "Production-style feed-forward benchmark ECU maps (BM): FQ, SOI, VGT over "
                           "torque demand x speed, bilinear, clamped at the edges; smoke limiter; rate limits",
            "table_layout": "tables[name][i][j] is the value at axes.speed_rpm[i], axes.torque_demand_Nm[j]",
            "units": dict(UNITS),
            "axes": {"torque_demand_Nm": list(self.torque_demand_Nm), "speed_rpm": list(self.speed_rpm)},
            "tables": {name: [list(r) for r in getattr(self, name)] for name in MAP_NAMES},
            "smoke_limiter": {**_jsonable(asdict(self.smoke)), "units": _units(SmokeLimiter),
                              "sources": _sources(SmokeLimiter)},
            "rate_limits": {**asdict(self.rate), "units": _units(RateLimits), "sources": _sources(RateLimits)},
            "command_box": {**_jsonable(asdict(self.box)), "units": _units(CommandBox),
                            "sources": _sources(CommandBox)},
            "provenance": dict(self.provenance),
            "calibration": dict(self.calibration),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BenchmarkMaps:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            fmt = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"not a benchmark maps file: format {fmt!r}, expected {FORMAT!r}")
        try:
            def strip(x: dict[str, Any]) -> dict[str, Any]:
                return {k: v for k, v in x.items() if k not in ("units", "sources")}

            sm = strip(d["smoke_limiter"])
            bx = strip(d["command_box"])
            return cls(
                torque_demand_Nm=tuple(d["axes"]["torque_demand_Nm"]),
                speed_rpm=tuple(d["axes"]["speed_rpm"]),
                fuel_mg=d["tables"]["fuel_mg"],
                soi_deg_atdc=d["tables"]["soi_deg_atdc"],
                vgt_pct_open=d["tables"]["vgt_pct_open"],
                smoke=SmokeLimiter(**{**sm, "ve_speed_rpm": tuple(sm["ve_speed_rpm"]), "ve": tuple(sm["ve"])}),
                rate=RateLimits(**strip(d["rate_limits"])),
                box=CommandBox(**{k: tuple(v) for k, v in bx.items()}),
                provenance=dict(d.get("provenance", {})),
                calibration=dict(d.get("calibration", {})),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"benchmark maps file is incomplete or malformed: {type(exc).__name__}: {exc}") from exc

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n"

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_json())
        return path


def load_maps(path: str | Path) -> BenchmarkMaps:
    """Read a maps file; a missing, unreadable or malformed file raises with the path in the message."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"benchmark maps file {path} does not exist")
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"benchmark maps file {path} is not readable JSON: {exc}") from exc
    try:
        return BenchmarkMaps.from_dict(d)
    except ValueError as exc:
        raise ValueError(f"benchmark maps file {path}: {exc}") from exc


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def _units(cls: type) -> dict[str, str]:
    return {f.name: f.metadata["unit"] for f in cls.__dataclass_fields__.values() if "unit" in f.metadata}


def _sources(cls: type) -> dict[str, str]:
    return {f.name: f.metadata["source"] for f in cls.__dataclass_fields__.values() if "source" in f.metadata}

"""The engine plant: air path + per-cycle combustion + NOx sensor, stepped per engine cycle.

``EngineModel.step`` advances one engine cycle (``dt_s=None`` -> 120/n s):

1. the charge trapped at IVC is taken from the intake manifold state at the
   start of the step (mass from the volumetric efficiency, temperature T_im +
   dT_ivc);
2. combustion of that charge is evaluated once (``combustion.combustion_cycle``):
   IMEP, CA50, peak pressure, engine-out NOx, exhaust temperature rise;
3. the air path is integrated over the step with fixed substeps, the exhaust
   temperature of this cycle feeding the turbine;
4. brake torque = (IMEP_g - PMEP - FMEP) V_d / (4 pi), PMEP = mean (p_em - p_im)
   over the step (ideal gas-exchange loop), FMEP by Chen & Flynn;
5. the NOx sensor: a delay line of ``delay_sensor_cycles`` steps, then a
   first-order lag with time constant ``tau_sensor_s`` (exact discretisation
   over dt_s).

With another ``dt_s`` the air path is integrated over dt_s and the combustion
is taken as cycle-averaged at the current speed (the same IMEP, torque and NOx
for any dt_s: it is a mean-value model); the sensor delay counts steps, so it
equals cycles only when each step is one cycle.

Outputs are those of the end of the step: air-path states at the end, the
cycle's combustion quantities, cycle-mean air flow and exhaust temperature.

Noise (``NoiseParams``, off by default, drawn from a PCG64 ``Generator`` seeded
by ``seed``; four standard normals per step when on): the cycle's IMEP is
multiplied by ``1 + sigma_imep e0`` (cycle-to-cycle variation; it reaches the
torque, not the air path), and the torque, P_man and NOx sensor readings get
additive Gaussian noise (NOx sigma = max(5 ppm, 3 %)). ``nox_engine_ppm`` and
the air-path states stay noise-free.

``last_flows`` (not part of the output contract) holds the cycle-mean mass
flows (compressor, engine in, fuel, turbine) and the PMEP/FMEP/power split of
the last step, for balance checks.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import ParamSpec, TypeVar

import numpy as np

from fmu_common.signals import PLANT_INPUTS, SIGNALS
from fmu_common.vec_math import exp_s

from .airpath import R_A, AirPath
from .combustion import combustion_cycle, fmep_bar, get_grid
from .params import EngineParams, InitialConditions, NoiseParams

#: Output names of ``EngineModel.step`` / ``outputs`` (see fmu_common/signals.py for units).
PLANT_OUTPUTS: tuple[str, ...] = (
    "torque_Nm",
    "p_man_kPa",
    "nox_ppm",
    "nox_engine_ppm",
    "p_cyl_max_bar",
    "p_exh_kPa",
    "t_exh_K",
    "lambda_air",
    "turbo_speed_krpm",
    "imep_bar",
    "ca50_deg_atdc",
    "fuel_flow_kg_h",
    "bsfc_g_kWh",
    "bte_pct",
    "air_flow_kg_h",
    "torque_true_Nm",
    "p_man_true_kPa",
    "nox_true_ppm",
)

#: Saturation limits of the inputs: the physical ranges of the signal table.
INPUT_LIMITS: dict[str, tuple[float, float]] = {n: (SIGNALS[n].lo, SIGNALS[n].hi) for n in PLANT_INPUTS}

RAD_S_PER_KRPM = 1000.0 * 2.0 * math.pi / 60.0


def _check_finite(name: str, value: object) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got bool {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def _nox_reading(params: EngineParams, nox_ppm: float) -> float:
    """The NOx sensor's noise-free reading of ``nox_ppm`` (its gain and offset; not below 0)."""
    var = params.variation
    return max(nox_ppm * var.nox_sensor_gain + var.nox_sensor_offset_ppm, 0.0)


class EngineModel:
    """Cummins QSB4.5-like diesel plant, stepped once per engine cycle.

    Parameters
    ----------
    params: plant parameters (frozen dataclasses with units and sources).
    noise: cycle-to-cycle IMEP variation and sensor noise (off by default).
    seed: seed of the numpy ``Generator`` (PCG64) that draws the noise.
    """

    def __init__(
        self, params: EngineParams | None = None, noise: NoiseParams | None = None, seed: int = 0
    ) -> None:
        self.params = params if params is not None else EngineParams()
        self.noise = noise if noise is not None else NoiseParams()
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        self.seed = int(seed)
        p = self.params
        self._grid = get_grid(p.geometry, p.combustion.gamma_ptrace)
        self._air = AirPath(p.air, p.geometry.v_d_m3, p.p_amb_kPa * 1e3, p.T_amb_K,
                            p.variation.turbo_efficiency_factor)
        self.last_warnings: list[str] = []
        self.last_flows: dict[str, float] = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, seed: int | None = None) -> None:
        """Back to the initial condition in ``params.init`` (and reseed if ``seed`` is given)."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed!r}")
            self.seed = int(seed)
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        ic: InitialConditions = self.params.init
        u0 = ic.vgt_pos_pct_open / 100.0
        self._x = (
            ic.p_man_kPa * 1e3,
            ic.p_exh_kPa * 1e3,
            ic.turbo_speed_krpm * RAD_S_PER_KRPM,
            u0,
            u0,
        )
        self._nox_lag = ic.nox_sensor_ppm
        self._nox_delay = [ic.nox_sensor_ppm] * self.params.nox.delay_sensor_cycles
        self._k = 0
        self.last_warnings = []
        # outputs at the initial condition: the inputs of params.init, state frozen
        out, _, flows = self._evaluate(
            ic.fuel_mg, ic.soi_deg_atdc, ic.vgt_pos_pct_open, ic.speed_rpm, None, advance=False
        )
        out["nox_true_ppm"] = ic.nox_sensor_ppm
        out["nox_ppm"] = _nox_reading(self.params, ic.nox_sensor_ppm)
        self._out = out
        self.last_flows = flows

    def get_state(self) -> dict:
        """JSON-serialisable snapshot (air path, sensor lines, RNG, last outputs)."""
        return {
            "x": list(self._x),
            "nox_lag": self._nox_lag,
            "nox_delay": list(self._nox_delay),
            "k": self._k,
            "seed": self.seed,
            "rng": self._rng.bit_generator.state,
            "out": dict(self._out),
            "flows": dict(self.last_flows),
            "last_warnings": list(self.last_warnings),
        }

    def set_state(self, d: dict) -> None:
        """Restore a snapshot from :meth:`get_state` (validated before anything is changed)."""
        try:
            x = tuple(float(v) for v in d["x"])
            nox_lag = float(d["nox_lag"])
            nox_delay = [float(v) for v in d["nox_delay"]]
            k = int(d["k"])
            out = {name: float(d["out"][name]) for name in PLANT_OUTPUTS}
            flows = {str(a): float(b) for a, b in d.get("flows", {}).items()}
            warnings = [str(w) for w in d.get("last_warnings", [])]
            seed = int(d.get("seed", self.seed))
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = d["rng"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"invalid engine state: {exc}") from exc
        if len(x) != 5 or not all(math.isfinite(v) for v in (*x, nox_lag, *nox_delay)):
            raise ValueError("invalid engine state: air-path state must be 5 finite numbers")
        if len(nox_delay) != self.params.nox.delay_sensor_cycles:
            raise ValueError("invalid engine state: NOx delay line length does not match params")
        self._x = x  # type: ignore[assignment]
        self._nox_lag = nox_lag
        self._nox_delay = nox_delay
        self._k = k
        self._out = out
        self.last_flows = flows
        self.last_warnings = warnings
        self.seed = seed
        self._rng = rng

    def outputs(self) -> dict[str, float]:
        """Current outputs without stepping."""
        return dict(self._out)

    # ------------------------------------------------------------------- step
    def step(
        self,
        fuel_mg: float,
        soi_deg_atdc: float,
        vgt_pct_open: float,
        speed_rpm: float,
        dt_s: float | None = None,
    ) -> dict[str, float]:
        """Advance one engine cycle (or dt_s) and return the outputs at its end.

        Raises ``ValueError`` (state untouched) for NaN/inf inputs, speed_rpm <= 0
        or dt_s <= 0; saturates finite out-of-range inputs with a warning in
        ``last_warnings``.
        """
        fuel = _check_finite("fuel_mg", fuel_mg)
        soi = _check_finite("soi_deg_atdc", soi_deg_atdc)
        vgt = _check_finite("vgt_pct_open", vgt_pct_open)
        n = _check_finite("speed_rpm", speed_rpm)
        if n <= 0.0:
            raise ValueError(f"speed_rpm must be > 0, got {n!r}")
        if dt_s is not None:
            dt = _check_finite("dt_s", dt_s)
            if dt <= 0.0:
                raise ValueError(f"dt_s must be > 0, got {dt!r}")
        else:
            dt = None
        warnings: list[str] = []
        vals = {"fuel_mg": fuel, "soi_deg_atdc": soi, "vgt_pct_open": vgt, "speed_rpm": n}
        for name, (lo, hi) in INPUT_LIMITS.items():
            v = vals[name]
            if v < lo or v > hi:
                s = lo if v < lo else hi
                warnings.append(f"{name}={v:g} outside [{lo:g}, {hi:g}], saturated to {s:g}")
                vals[name] = s
        out, new, flows = self._evaluate(
            vals["fuel_mg"],
            vals["soi_deg_atdc"],
            vals["vgt_pct_open"],
            vals["speed_rpm"],
            dt,
            advance=True,
        )
        # commit (nothing above mutates self)
        self._x, self._nox_lag, self._nox_delay, rng_used = new
        self._k += 1
        self._out = out
        self.last_flows = flows
        self.last_warnings = warnings
        del rng_used
        return dict(out)

    def _evaluate(
        self,
        fuel: float,
        soi: float,
        vgt: float,
        n: float,
        dt: float | None,
        advance: bool,
    ) -> tuple[dict[str, float], tuple, dict[str, float]]:
        """Compute one step without mutating the model (except drawing noise)."""
        p = self.params
        geo = p.geometry
        cp = p.combustion
        air = self._air
        if dt is None:
            dt = 120.0 / n
        p_im, p_em, om, u, u_prev = self._x
        t_im = air.intake_temperature(p_im, om)
        t_ivc = t_im + p.air.dt_ivc_K
        m_air = air.eta_vol(p_im, n) * p_im * self._grid.v_d_cyl / (R_A * t_im)
        var = p.variation
        fuel = fuel * var.injector_delivery_factor  # the fuel burnt
        imep_g, ca50, p_max, lam, nox_eng, dt_exh, _eta_ig, _soc = combustion_cycle(
            self._grid, cp, p.nox, fuel, soi + var.soi_offset_deg, n, p_im, t_ivc, m_air,
            var.ignition_delay_factor,
        )
        w_f = fuel * 1e-6 * geo.n_cyl * n / 120.0
        if advance:
            x_new, means = air.integrate(self._x, vgt / 100.0, n, w_f, dt_exh, dt)
        else:
            x_new = self._x
            w_ei0 = m_air * geo.n_cyl * n / 120.0
            means = (p_im, p_em, w_ei0, w_ei0, w_ei0 + w_f, t_ivc + dt_exh)
        pim_m, pem_m, wei_m, wc_m, wt_m, tem_m = means
        s_p = 2.0 * geo.stroke_m * n / 60.0
        noise = self.noise
        on = noise.enabled and advance
        if on:
            e = self._rng.standard_normal(4)
            e0, e1, e2, e3 = float(e[0]), float(e[1]), float(e[2]), float(e[3])
            imep_g = imep_g * (1.0 + noise.imep_rel_sigma * e0)
        pmep = (pem_m - pim_m) * 1e-5
        fmep = fmep_bar(cp, p_max, s_p) * var.friction_factor
        bmep = imep_g - pmep - fmep
        torque_true = bmep * 1e5 * geo.v_d_m3 / (4.0 * math.pi)
        # NOx sensor: delay line then first-order lag
        if advance:
            line = self._nox_delay + [nox_eng]
            x_in = line.pop(0)
            a = exp_s(-dt / p.nox.tau_sensor_s)
            nox_lag = a * self._nox_lag + (1.0 - a) * x_in
        else:
            line = list(self._nox_delay)
            nox_lag = self._nox_lag
        # the sensors: gain and offset, then the noise
        torque_meas = torque_true * var.torque_sensor_gain + var.torque_sensor_offset_Nm
        p_man_meas = x_new[0] * 1e-3 * var.p_man_sensor_gain + var.p_man_sensor_offset_kPa
        nox_meas = nox_lag * var.nox_sensor_gain + var.nox_sensor_offset_ppm
        if on:
            torque_meas += noise.torque_sigma_Nm * e1
            p_man_meas += noise.p_man_sigma_kPa * e2
            nox_meas += max(noise.nox_sigma_min_ppm, noise.nox_sigma_rel * nox_lag) * e3
        if nox_meas < 0.0:
            nox_meas = 0.0
        power_kW = torque_true * 2.0 * math.pi * n / 60.0 * 1e-3
        fuel_kg_h = w_f * 3600.0
        fuel_power_kW = w_f * cp.q_hv_J_kg * 1e-3
        bsfc = min(fuel_kg_h * 1e3 / power_kW, 5000.0) if power_kW > 0.0 else 0.0
        bte = 100.0 * power_kW / fuel_power_kW if fuel_power_kW > 1e-9 else 0.0
        bte = min(max(bte, -100.0), 60.0)
        out = {
            "torque_Nm": torque_meas,
            "p_man_kPa": p_man_meas,
            "nox_ppm": nox_meas,
            "nox_engine_ppm": nox_eng,
            "p_cyl_max_bar": p_max,
            "p_exh_kPa": x_new[1] * 1e-3,
            "t_exh_K": tem_m,
            "lambda_air": lam,
            "turbo_speed_krpm": x_new[2] / RAD_S_PER_KRPM,
            "imep_bar": imep_g,
            "ca50_deg_atdc": min(ca50, 80.0),  # later than 80 CAD reported as 80
            "fuel_flow_kg_h": fuel_kg_h,
            "bsfc_g_kWh": bsfc,
            "bte_pct": bte,
            "air_flow_kg_h": wei_m * 3600.0,
            "torque_true_Nm": torque_true,
            "p_man_true_kPa": x_new[0] * 1e-3,
            "nox_true_ppm": nox_lag,
        }
        for k, v in out.items():
            if not math.isfinite(v):  # defensive: never hand out a non-finite number
                raise FloatingPointError(f"plant produced non-finite {k}; state kept")
        flows = {
            "W_c_kg_h": wc_m * 3600.0,
            "W_ei_kg_h": wei_m * 3600.0,
            "W_f_kg_h": fuel_kg_h,
            "W_t_kg_h": wt_m * 3600.0,
            "torque_true_Nm": torque_true,
            "pmep_bar": pmep,
            "fmep_bar": fmep,
            "brake_power_kW": power_kW,
            "fuel_power_kW": fuel_power_kW,
        }
        return out, (x_new, nox_lag, line, on), flows


class SteadyStateNotConverged(RuntimeWarning):
    """Warned by :func:`steady_state` when the state has not settled within ``max_cycles``
    (make it an error with ``warnings.simplefilter("error", SteadyStateNotConverged)``)."""


class SteadyState(dict[str, float]):
    """The settled outputs of :func:`steady_state` (a dict of the ``PLANT_OUTPUTS``) and how
    the settling ended, as attributes: ``converged`` (the air-path state changed by less
    than ``tol_rel`` in one cycle within ``max_cycles``), ``cycles`` (engine cycles stepped
    after the long steps) and ``change_rel`` (the largest relative change of the air-path
    state in the last cycle)."""

    def __init__(self, outputs: dict[str, float], converged: bool, cycles: int, change_rel: float) -> None:
        super().__init__(outputs)
        self.converged = bool(converged)
        self.cycles = int(cycles)
        self.change_rel = float(change_rel)


_P = ParamSpec("_P")
_R = TypeVar("_R", bound=Mapping[str, float])


class SteadyStateTally:
    """How many steady states a caller evaluated and how many did not converge: ``add`` each
    result (one without the ``converged`` flag, e.g. from a stand-in plant, counts as
    converged), or wrap the function that makes them with ``counted``."""

    def __init__(self) -> None:
        self.evaluated = 0
        self.not_converged = 0

    def add(self, result: _R) -> _R:
        """Count ``result``; returns it."""
        self.evaluated += 1
        self.not_converged += not getattr(result, "converged", True)
        return result

    def counted(self, fn: Callable[_P, _R]) -> Callable[_P, _R]:
        """``fn`` (returning steady states), each of its results counted into this tally."""

        def wrapped(*args: _P.args, **kwargs: _P.kwargs) -> _R:
            return self.add(fn(*args, **kwargs))

        return wrapped

    def merge(self, other: SteadyStateTally) -> None:
        """Add the counts of ``other`` (e.g. from a worker process)."""
        self.evaluated += other.evaluated
        self.not_converged += other.not_converged

    def __repr__(self) -> str:
        return f"SteadyStateTally(evaluated={self.evaluated}, not_converged={self.not_converged})"


def steady_state_start(
    fuel_mg: float, soi_deg_atdc: float, vgt_pct_open: float, speed_rpm: float, params: EngineParams | None = None
) -> tuple[EngineParams, InitialConditions, float]:
    """What :func:`steady_state` starts from: the parameters, the load-based initial guess and the first
    phase's step [s] (checked inputs; also the start of the C plant's steady state,
    ``cosim.sim.fmu_plant.steady_state``)."""
    params = params if params is not None else EngineParams()
    vals = [
        _check_finite(k, v)
        for k, v in (
            ("fuel_mg", fuel_mg),
            ("soi_deg_atdc", soi_deg_atdc),
            ("vgt_pct_open", vgt_pct_open),
            ("speed_rpm", speed_rpm),
        )
    ]
    if vals[3] <= 0.0:
        raise ValueError(f"speed_rpm must be > 0, got {vals[3]!r}")
    fuel = min(max(vals[0], 0.0), 120.0)
    n = min(max(vals[3], 500.0), 3000.0)
    guess = InitialConditions(
        p_man_kPa=min(max(params.p_amb_kPa + 1.2 * fuel * (n / 1500.0), 30.0), 450.0),
        p_exh_kPa=min(max(params.p_amb_kPa + 1.5 * fuel * (n / 1500.0), 30.0), 700.0),
        turbo_speed_krpm=min(max(40.0 + 1.5 * fuel * math.sqrt(n / 1500.0), 5.0), 240.0),
        vgt_pos_pct_open=min(max(float(vgt_pct_open), 0.0), 100.0),
        nox_sensor_ppm=0.0,
        fuel_mg=fuel,
        soi_deg_atdc=min(max(float(soi_deg_atdc), -30.0), 20.0),
        speed_rpm=n,
    )
    return params, guess, 6.0 * 120.0 / n


def steady_state_result(
    params: EngineParams, out: dict[str, float], converged: bool, cycles: int, change: float
) -> SteadyState:
    """:func:`steady_state`'s result from the last cycle's outputs (the NOx sensor then reads the
    settled engine-out NOx), warning where the state did not settle."""
    out["nox_true_ppm"] = out["nox_engine_ppm"]
    out["nox_ppm"] = _nox_reading(params, out["nox_engine_ppm"])
    if not converged:
        warnings.warn(
            "fmus.engine.steady_state: the state did not settle within max_cycles; the "
            "result is the last cycle's, flagged converged=False",
            SteadyStateNotConverged,
            stacklevel=3,
        )
    return SteadyState(out, converged, cycles, change)


def steady_state(
    fuel_mg: float,
    soi_deg_atdc: float,
    vgt_pct_open: float,
    speed_rpm: float,
    params: EngineParams | None = None,
    *,
    max_cycles: int = 600,
    tol_rel: float = 1e-7,
) -> SteadyState:
    """Noise-free settled outputs at constant inputs.

    The dynamic model is stepped at constant inputs from a load-based initial
    guess until the air-path state changes by less than ``tol_rel`` (relative)
    per cycle; the NOx sensor output is then the settled engine-out NOx.
    If that does not happen within ``max_cycles`` engine cycles the outputs of
    the last cycle are returned with ``converged`` False (see
    :class:`SteadyState`) and a :class:`SteadyStateNotConverged` warning.
    """
    params, guess, dt_long = steady_state_start(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm, params)
    m = EngineModel(replace(params, init=guess))
    out = m.outputs()
    # phase 1: long steps (the fixed point does not depend on the step size; the
    # combustion sees the charge of the start of each step, which only slows
    # convergence), phase 2: engine cycles until the state has settled.
    x_old = m._x
    for _ in range(60):
        m.step(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm, dt_s=dt_long)
        x = m._x
        if all(abs(a - b) < 1e-3 * abs(a) for a, b in zip(x[:3], x_old[:3], strict=True)):
            break
        x_old = x
    x_old = m._x
    converged, cycles, change = False, 0, math.inf
    while cycles < max_cycles:
        out = m.step(fuel_mg, soi_deg_atdc, vgt_pct_open, speed_rpm)
        cycles += 1
        x = m._x
        change = max(abs(a - b) / abs(a) if a else math.inf for a, b in zip(x[:3], x_old[:3], strict=True))
        if all(abs(a - b) < tol_rel * abs(a) for a, b in zip(x[:3], x_old[:3], strict=True)):
            converged = True
            break
        x_old = x
    return steady_state_result(params, out, converged, cycles, change)

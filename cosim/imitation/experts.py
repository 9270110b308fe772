"""Experts and plants: the LPV-MPC core (the paper's expert) or a synthetic feedback law
for development, what an expert was (for provenance), and the plant core."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from controllers_fmu.base import Command, Measurement
from fmu_common.signals import CONSTRAINTS

from ..common.provenance import repo_relative, sha256_file
from .config import DEFAULT_SVM_LPV


class SyntheticExpert:
    """A smooth nonlinear feedback law with memory, to develop and test the
    imitation pipeline without the LPV-MPC (not a model of the paper).

    fuel = ff(T_ref) + kp e + I,  I <- clip(I + ki e)   (PI with feed-forward
    from the calibration target T ≈ 5.1 FQ - 36 N·m, plant.md), rate limited;
    soi = 4.5 + 4 tanh((NOx - 300)/150)   (retard when NOx is high);
    vgt = 100 - 25 σ((fuel - 40)/8)       (close the vanes at high load);
    each clipped to the paper's constraint box.
    """

    def __init__(self, kp: float = 0.04, ki: float = 0.03, rate_mg: float = 6.0) -> None:
        self.kp, self.ki, self.rate_mg = kp, ki, rate_mg
        self.reset()

    def reset(self) -> None:
        self.integ = 0.0
        self.u_prev = np.array([30.0, 4.5, 85.0])

    def step(self, m: Measurement) -> Command:
        m.check_finite()
        e = m.torque_ref_Nm - m.torque_Nm
        self.integ = float(np.clip(self.integ + self.ki * e, -25.0, 25.0))
        ff = (m.torque_ref_Nm + 36.0) / 5.1
        fuel = ff + self.kp * e + self.integ
        fuel = float(np.clip(fuel, self.u_prev[0] - self.rate_mg, self.u_prev[0] + self.rate_mg))
        fuel = float(np.clip(fuel, *CONSTRAINTS["fuel_mg"]))
        soi = float(np.clip(4.5 + 4.0 * math.tanh((m.nox_ppm - 300.0) / 150.0), *CONSTRAINTS["soi_deg_atdc"]))
        vgt = float(np.clip(100.0 - 25.0 / (1.0 + math.exp(-(fuel - 40.0) / 8.0)), *CONSTRAINTS["vgt_pct_open"]))
        self.u_prev = np.array([fuel, soi, vgt])
        return Command(fuel, soi, vgt, {"solve_time_ms": 0.0})


def make_expert(kind: str, svm_lpv_path: Path = DEFAULT_SVM_LPV,
                mpc_parameters: dict[str, Any] | None = None) -> Any:
    """``"lpv-mpc"``: the LPV-MPC core over the SVM-LPV artifact (paper's expert),
    configured by ``mpc_parameters`` (LpvMPC.fmu parameter names, e.g. ``w_nox``; the
    FMU's defaults otherwise); ``"synthetic"``: :class:`SyntheticExpert`; ``"auto"``:
    lpv-mpc when its artifact exists, else synthetic (and says so)."""
    if kind == "auto":
        kind = "lpv-mpc" if Path(svm_lpv_path).exists() else "synthetic"
        if kind == "synthetic":
            print(f"note: {svm_lpv_path} not found, using the synthetic expert", file=sys.stderr)
    if kind == "synthetic":
        return SyntheticExpert()
    if kind == "lpv-mpc":
        from controllers_fmu.lpv import SvmLpvModel
        from controllers_fmu.mpc import LpvMpc
        from controllers_fmu.mpc.fmu_parameters import config_from_parameters

        return LpvMpc(SvmLpvModel.load(svm_lpv_path), config_from_parameters(dict(mpc_parameters or {})))
    raise ValueError(f"unknown expert {kind!r} (lpv-mpc, synthetic, auto)")


def expert_description(expert: Any, svm_lpv_path: Path | None) -> dict[str, Any]:
    """What the expert was: class, MPC configuration, model file (repository-relative) and
    its SHA-256."""
    d: dict[str, Any] = {"class": type(expert).__name__}
    cfg = getattr(expert, "cfg", None)
    if cfg is not None:
        try:
            d["config"] = json.loads(json.dumps(asdict(cfg), default=str))
        except TypeError:
            d["config"] = repr(cfg)
    if svm_lpv_path is not None and Path(svm_lpv_path).exists():
        d["model_file"] = repo_relative(svm_lpv_path)
        d["model_sha256"] = sha256_file(svm_lpv_path)
    return d


def expert_name(expert: Any) -> str:
    return "synthetic" if isinstance(expert, SyntheticExpert) else type(expert).__name__


def make_plant(seed: int, noise: bool = False, parameters: dict[str, float] | None = None) -> Any:
    """The plant of the in-process loops, on the nominal engine or on the one ``parameters`` describe
    (the FMU's parameter names: ``p_amb_kPa``, ``T_amb_K`` and those of ``fmus.engine.PlantVariation``).

    Without noise: EnginePlantNative.fmu driven in this process (``cosim.sim.fmu_plant.FmuPlant``),
    bit for bit the Python core's numbers at a twentieth of its cost, where a C compiler builds it;
    else, and with noise (seeded), the Python core ``fmus.engine.EngineModel``."""
    from fmus.engine import EngineModel, NoiseParams

    from ..sim.engines import engine_params
    from ..sim.fmu_plant import FmuPlant, native_plant_fmu

    fmu = None if noise else native_plant_fmu()
    if fmu is not None:
        return FmuPlant(fmu, parameters)  # checks the values as the core does
    params = engine_params(parameters) if parameters else None
    if noise:
        return EngineModel(params, noise=NoiseParams(enabled=True), seed=seed)
    return EngineModel(params, seed=seed)

"""The MPC settings a user can change as FMU parameters, and how they map onto
:class:`controllers_fmu.mpc.config.MpcConfig` (pure Python: the FMU shells register these; no FMI here).

Each entry: FMU parameter name, default (from ``MpcConfig()``), description
with its unit in brackets (what the parameter does).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from .config import MpcConfig

_D = MpcConfig()

#: (name, default, description) of every MPC FMU parameter.
MPC_PARAMETERS: tuple[tuple[str, Any, str], ...] = (
    ("horizon", _D.horizon, "[cycles] prediction horizon Np (paper: 5); the move is held over it (Nc = 1)"),
    ("w_torque", _D.w_torque, "[1/(N*m)^2] torque tracking weight per predicted step (paper: 0.009)"),
    ("w_nox", _D.w_nox, "[1/ppm^2] NOx minimisation weight per predicted step (paper: 0.0004)"),
    ("w_fuel", _D.w_fuel, "[1/mg^2] fuel minimisation weight per step of the horizon (default 0.00054; "
                          "paper: 0.06, which in raw units leaves a 25-50 % torque shortfall)"),
    ("w_du_fuel", _D.w_du[0], "[1/mg^2] move penalty on FQ(k) - FQ(k-1) (paper: 0.1)"),
    ("w_du_soi", _D.w_du[1], "[1/CAD^2] move penalty on SOI(k) - SOI(k-1) (paper: 0.1)"),
    ("w_du_vgt", _D.w_du[2], "[1/%^2] move penalty on VGT(k) - VGT(k-1) (paper: 0.1)"),
    ("w_slack_quadratic", _D.w_slack_quadratic, "[1/ppm^2] quadratic weight of the NOx-constraint slack"),
    ("w_slack_linear", _D.w_slack_linear, "[1/ppm] linear (exact-penalty) weight of the NOx-constraint slack"),
    ("nox_max_ppm", _D.nox_max_ppm, "[ppm] NOx upper limit, softened by the slack (paper: 500)"),
    ("fuel_min_mg", _D.u_min[0], "[mg/cyl/cycle] FQ lower limit (paper: 10)"),
    ("fuel_max_mg", _D.u_max[0], "[mg/cyl/cycle] FQ upper limit (paper: 80)"),
    ("soi_min_deg_atdc", _D.u_min[1], "[CAD aTDC] SOI lower limit (paper: -2)"),
    ("soi_max_deg_atdc", _D.u_max[1], "[CAD aTDC] SOI upper limit (paper: 11)"),
    ("vgt_min_pct_open", _D.u_min[2], "[%] VGT lower limit (paper: 70)"),
    ("vgt_max_pct_open", _D.u_max[2], "[%] VGT upper limit (paper: 100)"),
    ("max_iterations", _D.max_iterations, "[-] cap on QP solves per cycle for the LPV scheduling iteration"),
    ("bias_correction", any(_D.bias_states), "[-] offset-free output-disturbance estimate on torque and NOx on/off"),
    ("scheduling_method", _D.scheduling_method, "[-] LPV scheduling: 'newton' (exact SQP on the NLP), "
                                                "'frozen' (frozen-scheduling QP iterated), 'gauss_newton'"),
)


def config_from_parameters(values: dict[str, Any]) -> MpcConfig:
    """Build the MpcConfig from FMU parameter values (raises ``ValueError`` when invalid)."""
    v = {name: values.get(name, default) for name, default, _ in MPC_PARAMETERS}
    return dataclasses.replace(
        _D,
        horizon=int(v["horizon"]),
        w_torque=float(v["w_torque"]), w_nox=float(v["w_nox"]), w_fuel=float(v["w_fuel"]),
        w_du=(float(v["w_du_fuel"]), float(v["w_du_soi"]), float(v["w_du_vgt"])),
        w_slack_quadratic=float(v["w_slack_quadratic"]), w_slack_linear=float(v["w_slack_linear"]),
        nox_max_ppm=float(v["nox_max_ppm"]),
        u_min=(float(v["fuel_min_mg"]), float(v["soi_min_deg_atdc"]), float(v["vgt_min_pct_open"])),
        u_max=(float(v["fuel_max_mg"]), float(v["soi_max_deg_atdc"]), float(v["vgt_max_pct_open"])),
        max_iterations=int(v["max_iterations"]),
        bias_states=_D.bias_states if v["bias_correction"] else (False, False, False),
        scheduling_method=str(v["scheduling_method"]),
    )

"""LpvMPC.fmu: the LPV-MPC on the SVM-LPV model (paper Sec. 5), a thin shell over
``controllers_fmu.mpc``; the model artifact ``svm_lpv_1500rpm.npz/.json`` lies in the FMU's
resources, beside the full-range model ``svm_lpv_full_range`` (speed in the scheduling vector),
chosen by the string parameter ``model``. Parameters and diagnostics: see ``controllers_fmu/mpc/fmu_shell.py``."""

from __future__ import annotations

from typing import Any

from controllers_fmu.lpv import SvmLpvModel
from controllers_fmu.mpc.controller import LpvMpc
from controllers_fmu.mpc.fmu_shell import initialize_mpc, setup_mpc
from fmu_common.fmishell import ControllerShell


class LpvMPC(ControllerShell):
    """LPV-MPC on the SVM-LPV model (paper Sec. 5)."""

    description = "LPV-MPC on the SVM-LPV model (paper Sec. 5); one doStep = one engine cycle"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        setup_mpc(self, SvmLpvModel, LpvMpc, "svm_lpv_1500rpm.npz", ("svm_lpv_full_range",))

    def on_initialize(self) -> None:
        initialize_mpc(self)

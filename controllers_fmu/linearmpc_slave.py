"""LinearMPC.fmu: the linear MPC on the ARX model (paper Sec. 5, eq. 18), a thin shell over
``controllers_fmu.mpc``; the model artifact ``arx_1500rpm.npz/.json`` lies in the FMU's
resources. Parameters and diagnostics: see ``controllers_fmu/mpc/fmu_shell.py``."""

from __future__ import annotations

from typing import Any

from controllers_fmu.lpv import ArxModel
from controllers_fmu.mpc.controller import LinearMpc
from controllers_fmu.mpc.fmu_shell import initialize_mpc, setup_mpc
from fmu_common.fmishell import ControllerShell


class LinearMPC(ControllerShell):
    """Linear MPC on the ARX model (paper Sec. 5, eq. 18)."""

    description = "linear MPC on the ARX model (paper Sec. 5, eq. 18); one doStep = one engine cycle"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        setup_mpc(self, ArxModel, LinearMpc, "arx_1500rpm.npz")

    def on_initialize(self) -> None:
        initialize_mpc(self)

"""The small interface every controller core shares (no FMI in here).

A controller reads one :class:`Measurement` per engine cycle (plant outputs
of cycle k and the torque reference) and returns one :class:`Command` (the
plant inputs of cycle k) plus diagnostics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from fmu_common.signals import CONTROLLER_OUTPUTS

#: Order of the state vector x of every identified model (paper eq. 3).
STATE_NAMES: tuple[str, ...] = ("torque_Nm", "p_man_kPa", "nox_ppm")
#: Order of the input vector u of every identified model (paper eq. 3): the actuator commands.
INPUT_NAMES: tuple[str, ...] = CONTROLLER_OUTPUTS


@dataclass(frozen=True)
class Measurement:
    """What a controller sees at the start of cycle k."""

    torque_ref_Nm: float
    torque_Nm: float
    p_man_kPa: float
    nox_ppm: float
    speed_rpm: float

    def check_finite(self) -> None:
        """Raise ``ValueError`` naming the first non-finite field."""
        for k, v in self.__dict__.items():
            if not math.isfinite(v):
                raise ValueError(f"measurement {k} is not finite ({v!r})")

    @property
    def x(self) -> np.ndarray:
        """State vector [torque_Nm, p_man_kPa, nox_ppm]."""
        return np.array([self.torque_Nm, self.p_man_kPa, self.nox_ppm])


@dataclass(frozen=True)
class Command:
    """Actuator command for cycle k, with optional diagnostics."""

    fuel_mg: float
    soi_deg_atdc: float
    vgt_pct_open: float
    diagnostics: dict[str, float] = field(default_factory=dict)

    @property
    def u(self) -> np.ndarray:
        """Input vector [fuel_mg, soi_deg_atdc, vgt_pct_open]."""
        return np.array([self.fuel_mg, self.soi_deg_atdc, self.vgt_pct_open])


class Controller(Protocol):
    """Per-cycle controller core."""

    def reset(self) -> None: ...

    def step(self, m: Measurement) -> Command: ...


class StateSpaceModel(Protocol):
    """Discrete model x(k+1) = A(p) x(k) + B(p) u(k) + c(p), one step per engine cycle.

    x = [torque_Nm, p_man_kPa, nox_ppm], u = [fuel_mg, soi_deg_atdc, vgt_pct_open],
    all in physical units. For an LPV model the scheduling vector p is built
    from (x, u) by :meth:`scheduling` (the paper builds it from SOI and FQ);
    for a linear (ARX) model ``scheduling`` returns an empty vector and the
    matrices are constant.
    """

    def scheduling(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def matrices(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

"""The in-process closed loop the imitation pipeline runs on: :mod:`cosim.closed_loop`."""

from __future__ import annotations

from ..closed_loop import NOMINAL_U, closed_loop, run_metrics

__all__ = ["NOMINAL_U", "closed_loop", "run_metrics"]

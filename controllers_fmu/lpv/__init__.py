"""SVM-LPV and ARX models of the engine (paper Sec. 4; speed-scheduled variants beyond it), pure numpy/scipy.

Public API::

    SvmLpvModel, ArxModel    # both implement controllers_fmu.base.StateSpaceModel
    SpeedArxModel            # ARX affine in speed (the full-range comparison model)
    fit_svm_lpv, fit_arx, fit_speed_arx  # identification from transition pairs (x, u) -> x_next
    LpvProblem               # prepared data (RBF kernel), cheap re-fits for hyperparameter search
    ChebLpvProblem           # the same for the Chebyshev polynomial kernel (the default identification)
    cancellation_factor      # how many times the kernel expansion's terms exceed the output
    nrmse, simulate, one_step  # the project's NRMSE (RMSE / range, %), free-run and one-step prediction

Hyperparameter search (optuna, imported lazily) lives in ``.search``.
"""

from .arx import ArxModel, SpeedArxModel, fit_arx, fit_speed_arx
from .metrics import nrmse, one_step, simulate
from .svm import ChebLpvProblem, LpvProblem, LpvScaling, SvmLpvModel, cancellation_factor, fit_svm_lpv

__all__ = ["ArxModel", "ChebLpvProblem", "LpvProblem", "LpvScaling", "SpeedArxModel", "SvmLpvModel", "fit_arx",
           "fit_speed_arx", "cancellation_factor", "fit_svm_lpv", "nrmse", "one_step", "simulate"]

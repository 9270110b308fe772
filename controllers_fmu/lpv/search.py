"""Bayesian optimisation of the SVM-LPV hyperparameters (paper Sec. 4.2).

The paper's cost is ``J(γ, σ) = (1/N_CV) Σ_i (x̂(i) - x(i))²`` on a
validation set; we use the **free-run** simulation x̂ (the model's own
predictions fed back, as the model is used over the MPC horizon and as the
paper's test comparison is made) by default, or the one-step prediction
(``objective="one_step"``). States are normalised by the validation
standard deviation per state before squaring, so J is dimensionless and
mixes torque, P_man and NOx evenly. γ is one per state (the paper's
diagonal γ) unless ``per_state_gamma=False``. The search runs over
log10 γ_i and log10 σ with optuna's seeded TPE sampler (or GP sampler),
100 trials as in the paper. optuna is imported lazily, inside
:func:`optimize_hyperparameters`, so the core package needs only numpy/scipy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmu_common.vec_math import power_s

from .metrics import one_step, simulate
from .svm import ChebLpvProblem, LpvProblem, SvmLpvModel

#: Objective value given to a trial whose model diverges or fails.
J_FAIL = 1e3


@dataclass
class SearchResult:
    """Outcome of the search: best hyperparameters, model and per-trial history."""

    gamma: list[float]
    sigma: float | None  #: the RBF width (None for the Chebyshev kernel)
    value: float
    model: SvmLpvModel
    history: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    degree: int | None = None  #: the Chebyshev kernel's total degree (None for the RBF kernel)
    decay: float | None = None  #: the Chebyshev kernel's penalty growth per degree (None for the RBF kernel)


def validation_cost(model: Any, segments: Sequence[tuple[np.ndarray, np.ndarray]],
                    scale: np.ndarray, objective: str = "free_run") -> float:
    """J: mean over segments, samples and states of ((x̂ - x) / scale)².

    Each segment is (X (T+1, 3), U (T, 3)) with X[k+1] the response to U[k]. A candidate whose free
    run diverges (overflow: no warning, it is expected of bad hyperparameters) scores ``J_FAIL``.
    """
    num, den = 0.0, 0
    for X, U in segments:
        with np.errstate(over="ignore", invalid="ignore"):
            if objective == "free_run":
                Xh = simulate(model, X[0], U)[1:]
            elif objective == "one_step":
                Xh = one_step(model, X, U)
            else:
                raise ValueError(f"unknown objective {objective!r}")
            e = (Xh - X[1:]) / scale
            num += float(np.sum(e * e))
        den += e.size
    J = num / max(den, 1)
    return J if math.isfinite(J) and J < J_FAIL else J_FAIL


#: The grid every log10 hyper-parameter is rounded to before use (1e-4 of a decade: 0.023 % in the value).
#: The sampler (optuna's TPE) is not machine-independent by itself: its draws go through numpy's SIMD exp
#: and log and scipy's special functions (last bits), and it sorts its observations with numpy's default
#: argsort, whose order of equal keys follows the SIMD dispatch (x86-simd-sort on AVX2/AVX-512): with an
#: integer parameter among them, the search took another path after its first TPE trial when numpy ran
#: without AVX2. So the sampler sees only real-valued parameters (no equal observations), and the values
#: used are rounded to this grid, where a last-bit difference of a draw vanishes; 10^x is vec_math's
#: (libm's pow differs by platform).
LOG10_STEP = 1e-4


def on_grid(x: float, low: float) -> float:
    """x rounded to the grid low + k LOG10_STEP (the same float on every machine for nearby x)."""
    return low + round((x - low) / LOG10_STEP) * LOG10_STEP


def optimize_hyperparameters(
    problem: LpvProblem | ChebLpvProblem,
    validation: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    n_trials: int = 100,
    seed: int = 0,
    objective: str = "free_run",
    per_state_gamma: bool = True,
    log10_gamma: tuple[float, float] = (-1.0, 8.0),
    log10_sigma: tuple[float, float] = (-2.5, 3.0),
    log10_decay: tuple[float, float] = (0.0, 5.0),
    sampler: str = "tpe",
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> SearchResult:
    """Seeded Bayesian optimisation of (γ, σ) (RBF kernel) or (γ, degree) (Chebyshev kernel, the
    degree an integer in [1, ``problem.max_degree``]) minimising the validation cost J.

    Returns the best model refitted at the best trial's hyperparameters and
    the history (trial, value, best_so_far, gamma, sigma, seconds) for the
    convergence figure. Same inputs and seed give the same result.
    """
    import optuna  # lazy: optional dependency of the core

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    scale = np.std(np.vstack([X for X, _ in validation]), axis=0)
    scale[scale <= 0] = 1.0
    if sampler == "tpe":
        smp = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, n_trials))
    elif sampler == "gp":
        smp = optuna.samplers.GPSampler(seed=seed, n_startup_trials=min(10, n_trials))
    else:
        raise ValueError(f"unknown sampler {sampler!r}")
    study = optuna.create_study(direction="minimize", sampler=smp)
    history: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    best = math.inf

    cheb = getattr(problem, "basis", "rbf") == "chebyshev"

    def decade(trial: Any, name: str, bounds: tuple[float, float]) -> float:
        """10^x of a log10 hyper-parameter drawn by the sampler, x rounded to a grid of LOG10_STEP."""
        return power_s(10.0, on_grid(trial.suggest_float(name, *bounds), bounds[0]))

    def params_of(trial: Any) -> tuple[list[float], dict[str, Any]]:
        """(γ, the kernel's shape as keywords of ``problem.fit``)."""
        if per_state_gamma:
            g = [decade(trial, f"log10_gamma_{i}", log10_gamma) for i in range(3)]
        else:
            g = [decade(trial, "log10_gamma", log10_gamma)] * 3
        if cheb:
            # the degree drawn as a real number and rounded: equal values among the sampler's observations
            # of an integer parameter are sorted in an order numpy's SIMD dispatch decides (see LOG10_STEP)
            deg = min(max(math.floor(trial.suggest_float("degree_real", 0.5, problem.max_degree + 0.5) + 0.5), 1),
                      problem.max_degree)
            if log10_decay[1] <= log10_decay[0]:  # a fixed decay: not a dimension of the search
                return g, {"degree": deg, "decay": power_s(10.0, log10_decay[0])}
            return g, {"degree": deg, "decay": decade(trial, "log10_decay", log10_decay)}
        return g, {"sigma": decade(trial, "log10_sigma", log10_sigma)}

    def f(trial: Any) -> float:
        nonlocal best
        ts = time.perf_counter()
        g, shape = params_of(trial)
        try:
            J = validation_cost(problem.fit(g, **shape), validation, scale, objective)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            J = J_FAIL
        best = min(best, J)
        rec = {"trial": trial.number, "value": J, "best_so_far": best, "gamma": g, **shape,
               "seconds": time.perf_counter() - ts}
        history.append(rec)
        if callback is not None:
            callback(rec)
        return J

    study.optimize(f, n_trials=n_trials)
    bt = min(history, key=lambda r: (r["value"], r["trial"]))
    meta = {"hyperparameter_search": {"method": f"optuna {optuna.__version__} {sampler.upper()}Sampler",
                                      "seed": seed, "n_trials": n_trials, "objective": objective,
                                      "per_state_gamma": per_state_gamma, "best_trial": bt["trial"],
                                      "best_value": bt["value"], "log10_gamma_bounds": list(log10_gamma),
                                      **({"degree_bounds": [1, problem.max_degree],
                                          "log10_decay_bounds": list(log10_decay)} if cheb
                                         else {"log10_sigma_bounds": list(log10_sigma)}),
                                      "cost": "mean over validation samples and states of ((x_hat - x)/std_val)^2"}}
    keys = ("degree", "decay") if cheb else ("sigma",)
    model = problem.fit(bt["gamma"], **{k: bt[k] for k in keys}, meta=meta)
    return SearchResult(bt["gamma"], bt.get("sigma"), bt["value"], model, history, time.perf_counter() - t0,
                        bt.get("degree"), bt.get("decay"))

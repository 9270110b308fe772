"""Configuration of the imitation pipeline: data set, training recipe (ours and the
paper's), closed-loop evaluation; where its files lie, and how provenance names them."""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..common.paper import PAPER_ACCURACY  # noqa: F401 - re-exported for the package
from ..fmubuild.build import REPO

DEFAULT_SVM_LPV = REPO / "controllers_fmu" / "artifacts" / "svm_lpv_1500rpm.npz"



@dataclass(frozen=True)
class DataConfig:
    """Closed-loop data set: runs at constant speeds with random step torque references."""

    total_s: float = 2000.0  #: engine time over all runs [s] (paper: 2000 s)
    speeds_rpm: tuple[float, ...] = (1100.0, 1200.0, 1300.0, 1400.0, 1500.0, 1600.0, 1700.0)
    train_fraction: float = 0.8  #: first 80 % of each run trains (paper: 1600 of 2000 s)
    torque_lo_Nm: float = 40.0  #: reference range [N·m]
    torque_hi_Nm: float = 350.0
    hold_min_s: float = 1.5  #: hold time of each reference level [s]
    hold_max_s: float = 6.0
    warmup_cycles: int = 30  #: plant settles on the nominal command before recording
    noise: bool = False  #: plant noise (sensor, cycle-to-cycle)
    seed: int = 0
    #: the engines the runs are drawn from, each its plant parameters as (name, value) pairs (a population
    #: file's ``parameters``); empty: the nominal engine
    engines: tuple[tuple[tuple[str, float], ...], ...] = ()

    def __post_init__(self) -> None:
        if not (0.0 < self.train_fraction < 1.0):
            raise ValueError("train_fraction must be in (0, 1)")
        if self.total_s <= 0 or not self.speeds_rpm:
            raise ValueError("need total_s > 0 and at least one speed")

    def runs(self) -> list[tuple[float, dict[str, float]]]:
        """The runs of a data set or a DAgger round: (speed, plant parameters) each. On the nominal
        engine one run per speed; on engines, one run per engine (at least one per speed), the
        speeds and the engines each taken in turn."""
        if not self.engines:
            return [(s, {}) for s in self.speeds_rpm]
        n = max(len(self.speeds_rpm), len(self.engines))
        return [(self.speeds_rpm[i % len(self.speeds_rpm)], dict(self.engines[i % len(self.engines)]))
                for i in range(n)]


@dataclass(frozen=True)
class TrainConfig:
    """Training recipe. Defaults are OUR recipe; :func:`paper_recipe` gives the paper's."""

    epochs: int = 130  #: (paper recipe: 400)
    #: windows per mini-batch (paper: 512). 128: four times the updates per epoch at about the same
    #: cost per epoch on one CPU thread, so the schedule ends in a third of the paper's epochs
    batch_size: int = 128
    #: initial learning rate (paper: 0.01); 0.02 with the cosine schedule at mini-batch 128: with 0.01 the
    #: trade-off networks' SOI fitted worse than with the paper's recipe, with 0.005 worse still
    lr: float = 0.02
    #: "cosine": cosine decay from ``lr`` to ``lr * lr_floor`` over the run's epochs; "step": the
    #: paper's piecewise schedule, multiplied by ``lr_drop_factor`` every ``lr_drop_period`` epochs
    schedule: str = "cosine"
    lr_floor: float = 0.02  #: final learning rate of the cosine schedule, as a fraction of ``lr``
    lr_drop_period: int = 200  #: epochs between halvings of the step schedule (paper: 200)
    lr_drop_factor: float = 0.5  #: (paper: 0.5)
    #: learning rate each DAgger retraining starts at (None: where the first training's schedule
    #: ended); 0.0025 is where the paper's schedule ends after 400 epochs, the start of every
    #: DAgger retraining before the cosine schedule
    dagger_lr: float | None = 0.0025
    l2: float = 1e-4  #: L2 factor λ on weights (paper: 0.8; see module doc)
    window: int = 48  #: cycles per training window
    stride: int = 16  #: cycles between window starts
    burn_in: int = 12  #: leading cycles of a window left out of the loss
    hidden: int = 32  #: paper: 32 for FC, LSTM, FC
    activation: str = "relu"
    grad_clip: float | None = 1.0  #: global gradient-norm clip (None: off, MATLAB default)
    #: standardise the targets (False: physical units, as MATLAB's regression
    #: layer sees responses unless they are scaled by hand; sets L2's scale)
    standardise_outputs: bool = True
    #: torch threads. 1 by default: on this 2-core machine shared with other
    #: jobs, 2 threads ran one 512x64 batch 20x slower than 1 (5.7 s vs 0.28 s)
    threads: int = 1
    seed: int = 0
    time_budget_s: float = 540.0  #: training stops after this wall time (≤ 10 min)

    def __post_init__(self) -> None:
        if self.burn_in >= self.window:
            raise ValueError("burn_in must be shorter than the window")
        if self.activation not in ("relu", "tanh"):
            raise ValueError("activation must be relu or tanh")
        if self.schedule not in ("cosine", "step"):
            raise ValueError("schedule must be cosine or step")


def paper_recipe(base: TrainConfig | None = None) -> TrainConfig:
    """The paper's recipe: L2 = 0.8, no gradient clipping (MATLAB's default), mini-batch 512,
    400 epochs of the step schedule (0.01 halved every 200 epochs).

    Measured here (synthetic expert, 2000 s data set): with standardised
    targets the penalty dominates (0.4 ||W||² is 43 at initialisation against
    a half-MSE of at most 1.5), every weight matrix shrinks to ~0 and the
    network outputs the training mean: NRMSE 25/26/35 % (train) after 60
    epochs, against 1.2/0.7/1.7 % with L2 = 1e-4. With the targets in
    physical units (``standardise_outputs=False``, i.e. unscaled responses,
    which MATLAB's regression layer gets unless they are scaled by hand) the
    same λ = 0.8 trains: 3.6/17.9/5.7 % (train), 4.2/17.8/4.3 % (validation)
    after 100 epochs; SOI, the output with the smallest variance in physical
    units, is the one left behind.
    """
    return replace(base or TrainConfig(), l2=0.8, grad_clip=None, batch_size=512, epochs=400, lr=0.01,
                   schedule="step", dagger_lr=None)


@dataclass(frozen=True)
class EvalConfig:
    """Unseen closed-loop check (paper Fig. "LPV-MPC and imitative LPV-MPC comparison")."""

    speeds_rpm: tuple[float, ...] = (1500.0, 1200.0)
    duration_s: float = 60.0
    seed: int = 12345  #: distinct from the data seeds: an unseen reference

"""Training (PyTorch): behaviour cloning (:func:`train`, the paper's recipe or ours), the
accuracy of a trained network, and DAgger (:func:`dagger`; Ross, Gordon & Bagnell,
AISTATS 2011): the network drives, the expert labels, the data are aggregated and the
network is retrained."""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from torch import nn

from controllers_fmu.imitation import OUTPUT_FEATURES
from controllers_fmu.lpv import nrmse
from fmu_common.signals import cycle_time_s

from ..sim.closed_loop import run_in_process
from .config import DataConfig, TrainConfig
from .dataset import Episode, Normalisation, torque_reference
from .experts import make_plant
from .export import core_from
from .network import ImitationNet, make_windows

# MKL, the BLAS of torch's x86-64 wheels, picks its code path by the CPU's instruction set (AVX-512, AVX2,
# SSE4.2), and its products' last bits with it: a network trained on a laptop came out another network.
# Its reproducible mode runs one path on every CPU that has it: AVX2's where the CPU has AVX2 (the same
# network on every such x86-64 CPU, AVX-512 ones included), the SSE2 one ("COMPATIBLE", about 1.6x
# slower in the LSTM's products) elsewhere. MKL reads the variable at its first call (torch's import
# makes none), so a process whose MKL already ran keeps its mode.
os.environ.setdefault("MKL_CBWR", "AVX2" if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")
                      else "COMPATIBLE")


def _param_groups(model: nn.Module, l2: float) -> list[dict[str, Any]]:
    weights = [p for n, p in model.named_parameters() if "weight" in n]
    biases = [p for n, p in model.named_parameters() if "weight" not in n]
    return [{"params": weights, "weight_decay": l2}, {"params": biases, "weight_decay": 0.0}]


def half_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """MATLAB's half mean squared error: ½ Σ_outputs (ŷ - y)², mean over unmasked cycles."""
    se = 0.5 * ((pred - target) ** 2).sum(dim=-1)
    return (se * mask).sum() / mask.sum().clamp_min(1.0)


def without_onednn(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run ``fn`` with torch's oneDNN (mkldnn) kernels off: their code path, and their results' last
    bits, follow the CPU's instruction set (measured: ``ONEDNN_MAX_CPU_ISA=AVX2`` gave another network);
    ATen's own kernels give the same bits on every CPU with AVX2 (``tests/test_same_numbers.py``)."""

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        before = torch.backends.mkldnn.enabled  # (its flags() context also sets TF32 and warns about it)
        torch.backends.mkldnn.enabled = False
        try:
            return fn(*args, **kwargs)
        finally:
            torch.backends.mkldnn.enabled = before

    return wrapped


@without_onednn
def train(
    eps: Sequence[Episode],
    cfg: TrainConfig,
    model: ImitationNet | None = None,
    norm: Normalisation | None = None,
    epochs: int | None = None,
    progress: bool = True,
    desc: str = "training",
) -> tuple[ImitationNet, Normalisation, dict[str, Any]]:
    """Train (or, given ``model``, continue training) on the episodes' training segments."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    norm = norm or Normalisation.fit(eps, cfg.standardise_outputs)
    if model is None:
        model = ImitationNet(cfg.hidden, cfg.activation)
    X, Y, M = make_windows(eps, norm, cfg.window, cfg.stride, cfg.burn_in)
    opt = torch.optim.Adam(_param_groups(model, cfg.l2), lr=cfg.lr)
    n_ep = cfg.epochs if epochs is None else epochs
    sched: torch.optim.lr_scheduler.LRScheduler
    if cfg.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, n_ep), eta_min=cfg.lr * cfg.lr_floor)
    else:
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_drop_period, gamma=cfg.lr_drop_factor)
    hist: dict[str, Any] = {"loss": [], "windows": int(X.shape[0])}
    t0, c0 = time.perf_counter(), time.process_time()
    bar = tqdm(range(n_ep), desc=desc, disable=not progress)
    for _ in bar:
        perm = torch.randperm(X.shape[0], generator=gen)
        tot, cnt = 0.0, 0
        model.train()
        for b in range(0, X.shape[0], cfg.batch_size):
            idx = perm[b : b + cfg.batch_size]
            pred, _ = model(X[idx])
            loss = half_mse(pred, Y[idx], M[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip is not None:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            tot += loss.item() * len(idx)
            cnt += len(idx)
        sched.step()
        hist["loss"].append(tot / cnt)
        bar.set_postfix(loss=f"{tot / cnt:.4f}", lr=f"{sched.get_last_lr()[0]:.1e}")
        if time.perf_counter() - t0 > cfg.time_budget_s:
            hist["stopped_by_time_budget"] = True
            break
    hist["epochs_run"] = len(hist["loss"])
    hist["final_lr"] = float(sched.get_last_lr()[0])
    hist["train_time_s"] = time.perf_counter() - t0
    hist["train_cpu_s"] = time.process_time() - c0  #: this process's CPU time: less load-dependent than the wall
    l2_term = 0.5 * cfg.l2 * sum(float((p.detach() ** 2).sum()) for n, p in model.named_parameters() if "weight" in n)
    hist["final_data_loss"] = hist["loss"][-1] if hist["loss"] else math.nan
    hist["final_l2_term"] = l2_term
    hist["weight_norm"] = math.sqrt(sum(float((p.detach() ** 2).sum()) for p in model.parameters()))
    return model, norm, hist


@without_onednn
@torch.no_grad()
def predict_runs(model: ImitationNet, norm: Normalisation, eps: Sequence[Episode]) -> list[np.ndarray]:
    """Stateful prediction from the zero state over each whole episode (physical units)."""
    model.eval()
    out = []
    for e in eps:
        xn = torch.tensor(norm.x(e.features)[None], dtype=torch.float32)
        yn, _ = model(xn)
        out.append(norm.y_inv(yn[0].double().numpy()))
    return out


def accuracy(model: ImitationNet, norm: Normalisation, eps: Sequence[Episode]) -> dict[str, dict[str, float]]:
    """NRMSE [%] per output on the training and the validation segments
    (``controllers_fmu.lpv.nrmse``: RMSE / range of the expert signal)."""
    preds = predict_runs(model, norm, eps)
    res: dict[str, dict[str, float]] = {}
    for split in ("train", "validation"):
        yt, yp = [], []
        for e, p in zip(eps, preds, strict=True):
            sl = slice(0, e.n_train) if split == "train" else slice(e.n_train, None)
            yt.append(e.targets[sl])
            yp.append(p[sl])
        v = nrmse(np.concatenate(yt), np.concatenate(yp))
        res[split] = {k: float(x) for k, x in zip(OUTPUT_FEATURES, v, strict=True)}
    return res


def dagger(
    eps: list[Episode],
    model: ImitationNet,
    norm: Normalisation,
    cfg: TrainConfig,
    data_cfg: DataConfig,
    expert_factory: Callable[[], Any],
    rounds: int,
    round_s: float,
    epochs: int,
    beta: float = 0.0,
    progress: bool = True,
    lr: float | None = None,
) -> tuple[ImitationNet, list[Episode], list[dict[str, Any]]]:
    """DAgger rounds: network drives, expert labels, aggregate, retrain (warm start,
    the same normalisation). Returns the model, the aggregated episodes and a log.

    Each retraining starts at ``lr`` (default: where the first training's
    schedule ended) and decays by ``cfg.schedule`` over its ``epochs`` (the step
    schedule halves it halfway): restarting a converged network at the initial
    0.01 for a short run ended it at a high learning rate and made it worse in
    closed loop (measured: 1200 rpm load error 9 % -> 76 %).
    """
    cfg = replace(cfg, lr=lr if lr is not None else cfg.lr, lr_drop_period=max(1, epochs // 2))
    agg = list(eps)
    log: list[dict[str, Any]] = []
    for r in range(rounds):
        plan = data_cfg.runs()
        ss = np.random.SeedSequence([data_cfg.seed, 7919, r]).spawn(len(plan))
        new = []
        for (speed, engine), s in zip(plan, ss, strict=True):
            ref_seed, plant_seed = (int(v) % 2**31 for v in s.generate_state(2))
            n = int(round(round_s / len(plan) / cycle_time_s(speed)))
            ref = torque_reference(n, ref_seed, data_cfg, speed)
            run = run_in_process(make_plant(plant_seed, data_cfg.noise, engine), core_from(model, norm), ref, speed,
                                 expert=expert_factory(), beta=beta, warmup_cycles=data_cfg.warmup_cycles)
            new.append(Episode(run["features"], run["label"], float(speed), n,
                               {"kind": f"dagger round {r + 1}", "speed_rpm": float(speed), "n_cycles": n,
                                "reference_seed": ref_seed, "plant_seed": plant_seed, "beta": beta}))
        agg.extend(new)
        model, _, hist = train(agg, cfg, model=model, norm=norm, epochs=epochs, progress=progress,
                               desc=f"DAgger round {r + 1}/{rounds}")
        log.append({"round": r + 1, "new_cycles": int(sum(len(e.features) for e in new)),
                    "train_time_s": hist["train_time_s"], "train_cpu_s": hist["train_cpu_s"],
                    "final_loss": hist["final_data_loss"]})
    return model, agg, log

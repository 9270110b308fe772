"""Imitation controller: numpy core vs torch, clipping, state, NaN, files, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from controllers_fmu.base import Measurement
from controllers_fmu.imitation import (
    TENSOR_NAMES,
    ImitationController,
    default_weights_path,
    load_weights,
)
from cosim import imitation as im
from fmu_common.signals import CONSTRAINTS

BOUNDS = {k: CONSTRAINTS[k] for k in ("fuel_mg", "soi_deg_atdc", "vgt_pct_open")}


def _norm() -> im.Normalisation:
    return im.Normalisation(
        in_mean=np.array([200.0, 0.0, 250.0, 160.0, 1400.0]),
        in_std=np.array([90.0, 25.0, 120.0, 35.0, 200.0]),
        out_mean=np.array([42.0, 4.5, 85.0]),
        out_std=np.array([15.0, 3.0, 8.0]),
    )


def _model(activation: str, seed: int = 3) -> im.ImitationNet:
    torch.manual_seed(seed)
    m = im.ImitationNet(32, activation)
    with torch.no_grad():  # larger than default weights: exercise the nonlinearities
        for p in m.parameters():
            p.mul_(2.0)
    return m


def _features(T: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tq = rng.uniform(0, 400, T)
    return np.column_stack(
        [tq, rng.uniform(0, 400, T) - tq, rng.uniform(0, 800, T), rng.uniform(100, 250, T), rng.uniform(1000, 1800, T)]
    )


@pytest.mark.parametrize("use_scipy", [False, True])
@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_numpy_core_equals_torch(activation: str, use_scipy: bool) -> None:
    model, norm = _model(activation), _norm()
    X = _features(300)
    with torch.no_grad():
        md = model.double()
        yn, _ = md(torch.tensor(norm.x(X)[None], dtype=torch.float64))
        y_torch = norm.y_inv(yn[0].numpy())
    core = ImitationController(im.weight_arrays(model.float(), norm), activation=activation, bounds=BOUNDS,
                               use_scipy=use_scipy)
    assert core.use_scipy == use_scipy
    y_core = core.forward_sequence(X)
    assert np.max(np.abs(y_core - y_torch)) < 1e-6
    # the same through step(): clipped torch outputs, state carried
    core.reset()
    for k in range(50):
        f = X[k]
        c = core.step(Measurement(f[1] + f[0], f[0], f[3], f[2], f[4]))
        want = [np.clip(y_torch[k, i], *BOUNDS[n]) for i, n in enumerate(BOUNDS)]
        assert np.allclose([c.fuel_mg, c.soi_deg_atdc, c.vgt_pct_open], want, atol=1e-6, rtol=0)
        assert c.diagnostics["solve_time_ms"] >= 0.0


def test_export_roundtrip_and_reader(tmp_path: Path) -> None:
    from safetensors.numpy import load_file

    model, norm = _model("relu"), _norm()
    p = im.export_weights(model, norm, tmp_path / "w.safetensors", {"provenance": {"seed": 1}})
    mine, meta = load_weights(p)
    ref = load_file(str(p))
    assert set(mine) == set(ref) == set(TENSOR_NAMES)
    for k in ref:
        assert mine[k].dtype == ref[k].dtype and np.array_equal(mine[k], ref[k])
    assert meta["activation"] == "relu"
    side = json.loads(p.with_suffix(".json").read_text())
    assert side["architecture"]["inputs"][1] == "torque_error_Nm"
    c_file = ImitationController(p)
    assert c_file.bounds == {k: tuple(v) for k, v in BOUNDS.items()}
    c_arr = ImitationController(im.weight_arrays(model, norm), activation="relu", bounds=BOUNDS)
    X = _features(40, seed=5)
    assert np.array_equal(c_file.forward_sequence(X), c_arr.forward_sequence(X))


def test_clip_nan_state_reset() -> None:
    model, norm = _model("relu"), _norm()
    arrays = im.weight_arrays(model, norm)
    arrays["fc4.bias"] = np.array([50.0, -50.0, 50.0], dtype=np.float32)  # drive outputs far out of the box
    c = ImitationController(arrays, activation="relu", bounds=BOUNDS)
    m = Measurement(250.0, 200.0, 150.0, 300.0, 1500.0)
    for _ in range(5):
        cmd = c.step(m)
        for name in BOUNDS:
            lo, hi = BOUNDS[name]
            assert lo <= getattr(cmd, name) <= hi
    assert cmd.fuel_mg == BOUNDS["fuel_mg"][1] and cmd.soi_deg_atdc == BOUNDS["soi_deg_atdc"][0]
    # NaN / inf: ValueError naming the field, state untouched
    s0 = c.get_state()
    for bad in (Measurement(math.nan, 200.0, 150.0, 300.0, 1500.0), Measurement(250.0, 200.0, 150.0, math.inf, 1500.0)):
        with pytest.raises(ValueError, match="not finite"):
            c.step(bad)
        assert c.get_state() == s0
    # state save/restore is JSON-serialisable and exact
    c2 = ImitationController(im.weight_arrays(model, norm), activation="relu", bounds=BOUNDS)
    for _ in range(7):
        c2.step(m)
    saved = json.loads(json.dumps(c2.get_state()))
    a = [c2.step(m).u for _ in range(3)]
    c2.set_state(saved)
    b = [c2.step(m).u for _ in range(3)]
    assert np.array_equal(np.array(a), np.array(b))
    with pytest.raises(ValueError):
        c2.set_state({"h": [0.0] * 3, "c": [0.0] * 3})
    with pytest.raises(ValueError):
        c2.set_state({"h": [math.nan] * 32, "c": [0.0] * 32})
    c2.reset()
    assert c2.get_state() == {"h": [0.0] * 32, "c": [0.0] * 32}
    fresh = ImitationController(im.weight_arrays(model, norm), activation="relu", bounds=BOUNDS)
    assert np.array_equal(c2.step(m).u, fresh.step(m).u)


def test_absurd_finite_measurement_stays_in_box(tmp_path: Path) -> None:
    import warnings

    p = im.export_weights(_model("relu"), _norm(), tmp_path / "w.safetensors", {})
    c = ImitationController(p, use_scipy=False)
    assert c.input_ranges == {k: tuple(v) for k, v in im.INPUT_RANGES.items()}
    assert c._clamp == (not c.gate_bound < 700.0)
    raw = ImitationController(im.weight_arrays(_model("relu"), _norm()), activation="relu", bounds=BOUNDS,
                              use_scipy=False)
    assert raw._clamp  # no input ranges: the clamp before exp stays on
    sp = ImitationController(p, use_scipy=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for ctrl in (c, raw, sp):
            for m in (Measurement(1e300, -1e300, 1e300, -1e300, 1e300), Measurement(-1e308, 1e308, 0.0, 1e10, 1.0)):
                cmd = ctrl.step(m)
                assert all(lo <= getattr(cmd, k) <= hi for k, (lo, hi) in BOUNDS.items())
            s = ctrl.get_state()
            assert np.all(np.isfinite(s["h"])) and np.all(np.isfinite(s["c"]))


def test_bad_weights(tmp_path: Path) -> None:
    arrays = im.weight_arrays(_model("relu"), _norm())
    with pytest.raises(ValueError, match="lack"):
        ImitationController({k: v for k, v in arrays.items() if k != "fc3.bias"}, activation="relu", bounds=BOUNDS)
    bad = dict(arrays)
    bad["fc1.weight"] = bad["fc1.weight"][:, :4]
    with pytest.raises(ValueError, match="shape"):
        ImitationController(bad, activation="relu", bounds=BOUNDS)
    with pytest.raises(ValueError, match="bounds"):
        ImitationController(arrays, activation="relu")
    p = im.export_weights(_model("relu"), _norm(), tmp_path / "w.safetensors", {})
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) - 100])
    with pytest.raises(ValueError):
        ImitationController(p)
    p.write_bytes(b"\xff" * 64)
    with pytest.raises(ValueError):
        ImitationController(p)


def test_windows_mask_burn_in() -> None:
    T = 100
    ep = im.Episode(_features(T), np.zeros((T, 3)) + 1.0, 1500.0, n_train=90)
    norm = im.Normalisation.fit([ep])
    X, Y, M = im.make_windows([ep], norm, window=32, stride=16, burn_in=8)
    starts = [0, 16, 32, 48, 58]  # last window ends at the training segment's end
    assert X.shape == (len(starts), 32, 5) and Y.shape == (len(starts), 32, 3)
    assert M[0].sum() == 32  # run start: the zero state is the true state
    assert all(float(M[i, :8].sum()) == 0.0 and float(M[i, 8:].sum()) == 24 for i in range(1, len(starts)))
    assert torch.allclose(X[-1, -1], torch.tensor(norm.x(ep.features[89]), dtype=torch.float32))


def test_training_is_deterministic_and_learns() -> None:
    rng = np.random.default_rng(0)
    T = 400
    F = _features(T, seed=2)
    # a target with memory: a low-passed function of the features
    Y = np.zeros((T, 3))
    for k in range(1, T):
        Y[k] = 0.8 * Y[k - 1] + 0.2 * np.array([F[k, 0] / 10, F[k, 2] / 100, F[k, 3] / 3])
    eps = [im.Episode(F, Y + rng.normal(0, 0.01, Y.shape), 1500.0, n_train=320)]
    cfg = im.TrainConfig(epochs=25, window=32, stride=8, burn_in=8, lr_drop_period=15)
    m1, n1, h1 = im.train(eps, cfg, progress=False)
    m2, _, _ = im.train(eps, cfg, progress=False)
    for (k, a), (_, b) in zip(m1.state_dict().items(), m2.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert h1["loss"][-1] < 0.5 * h1["loss"][0]
    acc = im.accuracy(m1, n1, eps)
    assert all(v < 15.0 for v in acc["train"].values())


def test_paper_recipe_l2_applies_to_weights_only() -> None:
    cfg = im.paper_recipe()
    assert cfg.l2 == 0.8 and cfg.batch_size == 512 and cfg.lr == 0.01 and cfg.lr_drop_period == 200
    assert cfg.epochs == 400 and cfg.schedule == "step" and cfg.dagger_lr is None
    # --quick --paper-recipe: the quick run's epochs, the paper's schedule
    quick = im.cli._settings(im.build_parser().parse_args(["--quick", "--paper-recipe"]))[1]
    assert quick.epochs == 30 and quick.schedule == "step" and quick.l2 == 0.8
    groups = im._param_groups(im.ImitationNet(), cfg.l2)
    assert groups[0]["weight_decay"] == 0.8 and groups[1]["weight_decay"] == 0.0
    assert all(p.dim() == 2 for p in groups[0]["params"]) and all(p.dim() == 1 for p in groups[1]["params"])


def test_quick_cli(tmp_path: Path) -> None:
    rc = im.main(["--quick", "--expert", "synthetic", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    w = tmp_path / "imitation_lstm.safetensors"
    side = json.loads(w.with_suffix(".json").read_text())
    for key in ("command", "seed", "git_commit", "training_time_s"):
        assert key in side["provenance"]
    assert set(side["accuracy"]["behaviour_cloning"]["validation"]) == {"fuel_mg", "soi_deg_atdc", "vgt_pct_open"}
    assert side["closed_loop_gap"]["with_dagger"] is not None
    c = ImitationController(w)
    cmd = c.step(Measurement(200.0, 150.0, 160.0, 200.0, 1500.0))
    assert np.all(np.isfinite(cmd.u))
    eps = im.load_dataset(tmp_path / "imitation_data.npz")
    assert len(eps) == 2 and json.loads((tmp_path / "imitation_data.json").read_text())["episodes"][0]["scenario"]


def test_shipped_network() -> None:
    p = default_weights_path()
    assert p.exists(), "no shipped network (python -m cosim train-imitation)"
    side = json.loads(p.with_suffix(".json").read_text())
    assert side["provenance"]["git_commit"] and side["accuracy"]["definition"]
    c = ImitationController(p)
    assert c.bounds == {k: tuple(v) for k, v in BOUNDS.items()}
    cmd = c.step(Measurement(200.0, 150.0, 160.0, 200.0, 1500.0))
    assert np.all(np.isfinite(cmd.u))


def test_shipped_network_matches_current_expert() -> None:
    """The shipped network was trained on the LPV-MPC as it is now (model file
    and controller configuration); retrain with ``python -m cosim train-imitation``
    when this fails."""
    p = default_weights_path()
    side = json.loads(p.with_suffix(".json").read_text())
    ex = side["expert"]
    assert ex["class"] == "LpvMpc"
    now = im.expert_description(im.make_expert("lpv-mpc"), im.DEFAULT_SVM_LPV)
    assert ex["model_sha256"] == now["model_sha256"], "SVM-LPV artifact changed since training"
    drop = {"source", "fallback"}  # "fallback" (one allowed value, "hold") was removed from MpcConfig
    assert {k: v for k, v in ex["config"].items() if k not in drop} == {
        k: v for k, v in now["config"].items() if k not in drop
    }, "LPV-MPC configuration changed since training"

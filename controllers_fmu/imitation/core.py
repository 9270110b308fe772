"""Lean numpy inference of the imitative LPV-MPC network (no torch).

Network (Norouzi et al. 2022, Sec. 6, Fig. "Structure of proposed network"):

    u = [torque_Nm, torque_ref_Nm - torque_Nm, nox_ppm, p_man_kPa, speed_rpm]
    a1 = act(W1 norm_in(u) + b1)                    FC 32
    h, c = LSTM(a1, h, c)                           LSTM 32 (PyTorch gate equations)
    a3 = act(W3 h + b3)                             FC 32
    y = denorm_out(W4 a3 + b4)                      FC 3 -> [fuel_mg, soi_deg_atdc, vgt_pct_open]

LSTM (PyTorch ``nn.LSTM``, which is Hochreiter & Schmidhuber 1997 with the
forget gate of Gers et al. 2000)::

    i = σ(W_ii a + b_ii + W_hi h + b_hi)    f = σ(W_if a + ... )
    g = tanh(W_ig a + ... )                o = σ(W_io a + ... )
    c' = f ⊙ c + i ⊙ g                     h' = o ⊙ tanh(c')

Speed: the weights are rearranged once at load time so that one cycle is a
handful of numpy calls on preallocated float64 buffers:

* input normalisation is folded into W1, output denormalisation into W4;
* every bias is folded in as an extra weight column over a constant 1;
* the LSTM's input and recurrent products are one product over the
  contiguous vector [a1, h, 1];
* all gates share one logistic evaluation (numpy's float64 ``exp`` is
  vectorised, its ``tanh`` is not; rows reordered to i, f, o, g): by default
  1 / (1 + exp(z)) on negated rows [-i, -f, -o, -2g] with numerator 2 on the
  g rows, tanh(x) = 2σ(2x) - 1 (numpy only); optionally
  ``scipy.special.expit`` on rows [i, f, o, +2g, -2g], tanh(x) = σ(2x) - σ(-2x)
  (one call instead of three, but measured 0.4-0.6 µs per step slower with
  scipy 1.17 on this project's machine: 8.3 against 7.7 µs; the two agree to
  1.5e-14 over 20 000 closed-loop steps);
* ``step`` clips the measurement to the signal table's physical ranges
  (``input_ranges``); a bound on every gate pre-activation over that box is
  computed at load time, and when it stays below 700 exp cannot overflow,
  so the clamp before ``exp`` is left out;
* [i, f] and [g, c] sit in contiguous buffers, so f ⊙ c + i ⊙ g is one
  product and one sum;
* ReLU takes a preallocated zero array (a scalar operand costs a conversion).

Equality with the PyTorch model is checked in tests/test_imitation.py.
"""

from __future__ import annotations

import json
import math
import time
from array import array
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load

from fmu_common.signals import CONTROLLER_OUTPUTS

from ..base import Command, Measurement

try:  # optional accelerator: one call for the logistic function (numpy needs three)
    from scipy.special import expit as _expit
except ImportError:  # pragma: no cover - numpy-only environments
    _expit = None

_perf_counter = time.perf_counter
_isfinite = math.isfinite
_new = object.__new__

#: Network input order (the paper's: T_out, e_Tout, NOx, P_man, n).
INPUT_FEATURES: tuple[str, ...] = (
    "torque_Nm",
    "torque_error_Nm",
    "nox_ppm",
    "p_man_kPa",
    "speed_rpm",
)
#: Network output order (the paper's FQ, SOI, VGT): the actuator commands.
OUTPUT_FEATURES: tuple[str, ...] = CONTROLLER_OUTPUTS

#: Tensor names, as PyTorch's ``state_dict`` of ``cosim.imitation.ImitationNet``
#: names them, plus the normalisation.
TENSOR_NAMES: tuple[str, ...] = (
    "fc1.weight", "fc1.bias",
    "lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0",
    "fc3.weight", "fc3.bias",
    "fc4.weight", "fc4.bias",
    "norm.in_mean", "norm.in_std", "norm.out_mean", "norm.out_std",
)
ACTIVATIONS: tuple[str, ...] = ("tanh", "relu")


def default_weights_path() -> Path:
    """The shipped network, ``controllers_fmu/artifacts/imitation_lstm.safetensors``
    (an FMU shell passes the copy in its own resources folder instead)."""
    return Path(__file__).resolve().parent.parent / "artifacts" / "imitation_lstm.safetensors"


def load_weights(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Tensors and metadata of a network file (``safetensors.numpy``, without torch; nothing
    in the file is executed). Raises ``FileNotFoundError`` if it is missing and
    ``ValueError`` naming the file if it is not a valid safetensors file.

    The file is read here, in Python, so that audit hooks see the read (the library's own
    ``load_file`` maps it from Rust, which the FMU resource audit could not observe)."""
    raw = Path(path).read_bytes()
    try:
        arrays = load(raw)
        with safe_open(str(path), framework="numpy") as f:
            meta = f.metadata() or {}
    except SafetensorError as exc:
        raise ValueError(f"{path}: not a valid safetensors file ({exc})") from exc
    return arrays, dict(meta)


def sequential_weights(a: np.ndarray) -> np.ndarray:
    """``a`` as a view that numpy's matmul does not hand to BLAS (a column stride of two doubles): its
    own inner loop then sums every product term after term from zero, the same bits whatever OpenBLAS
    kernel the CPU selects (BLAS kernels block the sums differently: the last bit moves). About 3x the
    time of BLAS's ``dot`` at these sizes, a few microseconds per step (tests/test_same_numbers.py)."""
    a = np.asarray(a, dtype=np.float64)
    wide = np.zeros((a.shape[0], 2 * a.shape[1]))
    wide[:, ::2] = a
    return wide[:, ::2]


class ImitationController:
    """Imitative LPV-MPC: the LSTM network as a per-cycle controller core.

    Parameters
    ----------
    weights:
        A safetensors file path, or a mapping with the arrays of
        :data:`TENSOR_NAMES` (physical-unit normalisation included).
    activation:
        Activation of the two FC-32 layers (``"tanh"`` or ``"relu"``); taken
        from the file's metadata when None.
    bounds:
        Output box {name: (lo, hi)} for fuel_mg, soi_deg_atdc, vgt_pct_open;
        when None it is read from the file's metadata ``"bounds"``, which the
        training writes from ``fmu_common.signals.CONSTRAINTS``.
    input_ranges:
        {feature: (lo, hi)} for :data:`INPUT_FEATURES`; ``step`` clips the
        measurement to it (a reading outside the sensor's physical range is
        taken at the range's edge). When None it is read from the metadata
        ``"input_ranges"`` (written from ``fmu_common.signals.SIGNALS``); without
        either, mean ± 1e6 std of the training inputs (keeps every
        intermediate finite; the gate clamp then stays on).
    use_scipy:
        Use ``scipy.special.expit`` for the gates (one call instead of three,
        yet measured slower, see the module doc); None or False: the numpy
        path. The package needs only numpy.

    ``step`` carries the LSTM state (h, c) from cycle to cycle; ``reset``
    zeroes it (the state the network was trained from).
    """

    def __init__(
        self,
        weights: str | Path | Mapping[str, np.ndarray],
        activation: str | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        input_ranges: Mapping[str, tuple[float, float]] | None = None,
        use_scipy: bool | None = None,
    ) -> None:
        meta: dict[str, str] = {}
        if isinstance(weights, (str, Path)):
            arrays, meta = load_weights(weights)
        else:
            arrays = {k: np.asarray(v) for k, v in weights.items()}
        missing = [k for k in TENSOR_NAMES if k not in arrays]
        if missing:
            raise ValueError(f"network weights lack tensors {missing}")
        act = activation or meta.get("activation")
        if act not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {act!r}")
        self.activation: str = act
        if bounds is None:
            if "bounds" not in meta:
                raise ValueError("no output bounds given and none in the weights' metadata")
            bounds = json.loads(meta["bounds"])
        self.bounds: dict[str, tuple[float, float]] = {
            k: (float(bounds[k][0]), float(bounds[k][1])) for k in OUTPUT_FEATURES
        }
        if input_ranges is None and "input_ranges" in meta:
            input_ranges = json.loads(meta["input_ranges"])
        if input_ranges is None:
            mu = np.asarray(arrays["norm.in_mean"], np.float64)
            sd = np.asarray(arrays["norm.in_std"], np.float64)
            input_ranges = {
                k: (float(mu[j] - 1e6 * sd[j]), float(mu[j] + 1e6 * sd[j]))
                for j, k in enumerate(INPUT_FEATURES)
            }
        self.input_ranges: dict[str, tuple[float, float]] = {
            k: (float(input_ranges[k][0]), float(input_ranges[k][1])) for k in INPUT_FEATURES
        }
        for k, (lo, hi) in self.input_ranges.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"bad input range for {k}: {(lo, hi)}")
        if use_scipy and _expit is None:
            raise ValueError("use_scipy=True but scipy is not importable")
        #: logistic function from numpy exp (three calls, the default) or scipy.special.expit
        #: (one call, slower); both equal the torch model to 1e-6
        self.use_scipy: bool = bool(use_scipy)
        self.metadata: dict[str, str] = dict(meta)
        self._build(arrays)
        self.reset()

    # ------------------------------------------------------------------ setup
    def _build(self, a: Mapping[str, np.ndarray]) -> None:
        f64 = np.float64
        w1 = np.asarray(a["fc1.weight"], f64)
        b1 = np.asarray(a["fc1.bias"], f64)
        wih = np.asarray(a["lstm.weight_ih_l0"], f64)
        whh = np.asarray(a["lstm.weight_hh_l0"], f64)
        bl = np.asarray(a["lstm.bias_ih_l0"], f64) + np.asarray(a["lstm.bias_hh_l0"], f64)
        w3 = np.asarray(a["fc3.weight"], f64)
        b3 = np.asarray(a["fc3.bias"], f64)
        w4 = np.asarray(a["fc4.weight"], f64)
        b4 = np.asarray(a["fc4.bias"], f64)
        in_mean = np.asarray(a["norm.in_mean"], f64)
        in_std = np.asarray(a["norm.in_std"], f64)
        out_mean = np.asarray(a["norm.out_mean"], f64)
        out_std = np.asarray(a["norm.out_std"], f64)
        n_in, n_out = len(INPUT_FEATURES), len(OUTPUT_FEATURES)
        n1, nh = w1.shape[0], whh.shape[1]
        shapes = {
            "fc1.weight": (w1.shape, (n1, n_in)),
            "lstm.weight_ih_l0": (wih.shape, (4 * nh, n1)),
            "lstm.weight_hh_l0": (whh.shape, (4 * nh, nh)),
            "fc3.weight": (w3.shape, (w3.shape[0], nh)),
            "fc4.weight": (w4.shape, (n_out, w3.shape[0])),
            "norm.in_std": (in_std.shape, (n_in,)),
            "norm.out_std": (out_std.shape, (n_out,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise ValueError(f"tensor {name} has shape {got}, expected {want}")
        for name in TENSOR_NAMES:
            if not np.all(np.isfinite(a[name])):
                raise ValueError(f"tensor {name} holds non-finite values")
        if np.any(in_std <= 0) or np.any(out_std <= 0):
            raise ValueError("normalisation standard deviations must be positive")
        n3 = w3.shape[0]
        self.n_hidden = nh
        # FC1 with input normalisation folded: W1 (x - m)/s + b1 = (W1/s) x + (b1 - (W1/s) m)
        w1n = w1 / in_std[None, :]
        shift = w1n[:, 0] * in_mean[0]  # W1n m, term after term (no BLAS: the same bits on every CPU)
        for j in range(1, w1n.shape[1]):
            shift = shift + w1n[:, j] * in_mean[j]
        self._w1 = np.ascontiguousarray(np.hstack([w1n, (b1 - shift)[:, None]]))
        i, f, g, o = (slice(k * nh, (k + 1) * nh) for k in range(4))
        wg = np.hstack([wih, whh, bl[:, None]])
        if self.use_scipy:
            # rows i, f, o, +2 g, -2 g: expit gives i, f, o, σ(2 z_g), σ(-2 z_g),
            # and tanh(x) = σ(2x) - σ(-2x)
            wg = np.vstack([wg[i], wg[f], wg[o], 2.0 * wg[g], -2.0 * wg[g]])
        else:
            # rows negated, -i, -f, -o, -2 g: 1 / (1 + exp(z)) gives i, f, o, σ(2 z_g),
            # the g numerator is 2, and tanh(x) = 2 σ(2x) - 1
            wg = np.vstack([-wg[i], -wg[f], -wg[o], -2.0 * wg[g]])
        self._wg = np.ascontiguousarray(wg)
        # upper bound of the gate pre-activations over the input box by interval
        # arithmetic (|h| < 1): below 700, exp cannot overflow and needs no clamp
        lo_x = np.array([v[0] for v in self.input_ranges.values()] + [1.0])
        hi_x = np.array([v[1] for v in self.input_ranges.values()] + [1.0])

        def interval(w: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            wp, wn = np.maximum(w, 0.0), np.minimum(w, 0.0)
            return wp @ lo + wn @ hi, wp @ hi + wn @ lo

        a_lo, a_hi = interval(self._w1, lo_x, hi_x)
        if self.activation == "relu":
            a_lo, a_hi = np.maximum(a_lo, 0.0), np.maximum(a_hi, 0.0)
        else:
            a_lo, a_hi = np.tanh(a_lo), np.tanh(a_hi)
        v_lo = np.concatenate([a_lo, -np.ones(nh), [1.0]])
        v_hi = np.concatenate([a_hi, np.ones(nh), [1.0]])
        self.gate_bound = float(np.max(interval(wg, v_lo, v_hi)[1]))
        self._clamp = (not self.use_scipy) and not self.gate_bound < 700.0
        self._w3 = np.ascontiguousarray(np.hstack([w3, b3[:, None]]))
        # FC4 with output denormalisation folded: y = s (W4 a + b4) + m
        self._w4 = np.ascontiguousarray(
            np.hstack([w4 * out_std[:, None], (b4 * out_std + out_mean)[:, None]])
        )
        # preallocated buffers
        # x and y are numpy views of array.array buffers: ``step`` writes and
        # reads their elements through the array.array (cheaper than ndarray
        # item access), the numpy calls see the same memory
        self._xa = array("d", [0.0] * n_in + [1.0])
        self._x = np.frombuffer(self._xa, dtype=np.float64)
        self._v = np.zeros(n1 + nh + 1)  # [a1, h, 1]
        self._v[n1 + nh] = 1.0
        nz = wg.shape[0]
        self._z = np.zeros(nz)  # [i, f, o, σ(2 z_g)(, σ(-2 z_g))]
        self._gc = np.zeros(2 * nh)  # [g, c]
        self._c = self._gc[nh:]
        self._g = self._gc[:nh]
        self._p = np.zeros(2 * nh)  # [i g, f c]
        self._t = np.zeros(nh)
        self._w = np.zeros(n3 + 1)  # [a3, 1]
        self._w[n3] = 1.0
        self._ya = array("d", [0.0] * n_out)
        self._y = np.frombuffer(self._ya, dtype=np.float64)
        # views (contiguous slices, valid as ``out=`` targets)
        self._a1 = self._v[:n1]
        self._h = self._v[n1 : n1 + nh]
        self._h1 = self._v[n1:]  # [h, 1]
        self._zif = self._z[: 2 * nh]
        self._zo = self._z[2 * nh : 3 * nh]
        self._zgp = self._z[3 * nh : 4 * nh]
        self._zgm = self._z[4 * nh :] if self.use_scipy else np.ones(nh)
        self._p0 = self._p[:nh]
        self._p1 = self._p[nh:]
        self._zero1 = np.zeros(n1)
        self._zero3 = np.zeros(n3)
        self._ones_z = np.ones(nz)
        self._numer_z = np.concatenate([np.ones(3 * nh), np.full(nh, 2.0)])
        self._cap_z = np.full(nz, 700.0)
        self._a3 = self._w[:n3]
        self._relu = self.activation == "relu"
        lo = [self.bounds[k][0] for k in OUTPUT_FEATURES]
        hi = [self.bounds[k][1] for k in OUTPUT_FEATURES]
        self._box = (*lo, *hi)
        r = [self.input_ranges[k] for k in INPUT_FEATURES]
        self._in_box = (*(v[0] for v in r), *(v[1] for v in r))
        self._forward = self._make_forward()

    # ------------------------------------------------------------- interface
    def reset(self) -> None:
        """Zero the LSTM hidden and cell state."""
        self._h[:] = 0.0
        self._c[:] = 0.0

    def forward(self, features: np.ndarray | list[float]) -> np.ndarray:
        """One network step on a raw feature vector (order :data:`INPUT_FEATURES`,
        physical units), the bare network: no input or output clipping.
        Updates (h, c); returns the outputs as a view of an internal buffer
        (copy it to keep it)."""
        x = self._x
        x[0], x[1], x[2], x[3], x[4] = features
        return self._forward()

    def _make_forward(self) -> Callable[[], np.ndarray]:
        """Build the per-step function as a closure over the buffers (free
        variables load faster than attributes): 12 numpy calls per step with
        scipy's ``expit``, 14 with numpy alone (15 if the clamp is needed). The four mat-vecs run on
        :func:`sequential_weights`: numpy's own loop, not BLAS, so every OpenBLAS kernel gives the
        same bits."""
        dot = np.matmul  # on the non-BLAS weights below: numpy's own loop, each sum term after term
        mul, sub, add, tanh, maximum = (
            np.multiply, np.subtract, np.add, np.tanh, np.maximum,
        )

        exp, divide, minimum, expit = np.exp, np.divide, np.minimum, _expit
        ones_z, numer_z, cap_z = self._ones_z, self._numer_z, self._cap_z
        clamp, scipy_path, relu = self._clamp, self.use_scipy, self._relu
        w1, wg, w3, w4 = (sequential_weights(a) for a in (self._w1, self._wg, self._w3, self._w4))
        x, v, z, gc, p, t, w, y = (
            self._x, self._v, self._z, self._gc, self._p, self._t, self._w, self._y,
        )
        a1, h, h1, a3, c, g = self._a1, self._h, self._h1, self._a3, self._c, self._g
        zif, zo, zgp, zgm, p0, p1 = self._zif, self._zo, self._zgp, self._zgm, self._p0, self._p1
        zero1, zero3 = self._zero1, self._zero3

        def forward() -> np.ndarray:
            dot(w1, x, out=a1)
            if relu:
                maximum(a1, zero1, out=a1)
            else:
                tanh(a1, out=a1)
            dot(wg, v, out=z)
            if scipy_path:
                expit(z, out=z)  # i, f, o, σ(2 z_g), σ(-2 z_g)
            else:
                if clamp:
                    minimum(z, cap_z, out=z)
                exp(z, out=z)
                add(z, ones_z, out=z)
                divide(numer_z, z, out=z)  # i, f, o, 2 σ(2 z_g)
            sub(zgp, zgm, out=g)  # g = tanh(z_g)
            mul(zif, gc, out=p)  # [i g, f c]
            add(p0, p1, out=c)  # c' = f c + i g
            tanh(c, out=t)
            mul(zo, t, out=h)  # h' = o tanh(c')
            dot(w3, h1, out=a3)
            if relu:
                maximum(a3, zero3, out=a3)
            else:
                tanh(a3, out=a3)
            dot(w4, w, out=y)
            return y

        return forward

    def forward_sequence(self, features: np.ndarray) -> np.ndarray:
        """Run (T, 5) raw features from the current state; (T, 3) outputs (bare
        network, as :meth:`forward`)."""
        feats = np.asarray(features, dtype=np.float64)
        out = np.empty((feats.shape[0], len(OUTPUT_FEATURES)))
        for k in range(feats.shape[0]):
            self._x[: len(INPUT_FEATURES)] = feats[k]
            out[k] = self._forward()
        return out

    def step(self, m: Measurement) -> Command:
        """One engine cycle: measurement of cycle k -> clipped command of cycle k.

        A non-finite measurement raises ``ValueError`` (naming the field)
        before the LSTM state is touched. A finite one is clipped to
        ``input_ranges`` (when known) before the network sees it.
        """
        t0 = _perf_counter()
        tq = m.torque_Nm
        ref = m.torque_ref_Nm
        nox = m.nox_ppm
        pman = m.p_man_kPa
        n = m.speed_rpm
        if not _isfinite(tq + ref + nox + pman + n):
            m.check_finite()  # raises, naming the field (a finite sum overflow goes on)
        err = ref - tq
        a0, a1, a2, a3, a4, b0, b1, b2, b3, b4 = self._in_box  # input_ranges
        tq = a0 if tq < a0 else (b0 if tq > b0 else tq)
        err = a1 if err < a1 else (b1 if err > b1 else err)
        nox = a2 if nox < a2 else (b2 if nox > b2 else nox)
        pman = a3 if pman < a3 else (b3 if pman > b3 else pman)
        n = a4 if n < a4 else (b4 if n > b4 else n)
        x = self._xa
        x[0] = tq
        x[1] = err
        x[2] = nox
        x[3] = pman
        x[4] = n
        self._forward()
        fuel, soi, vgt = self._ya
        lo0, lo1, lo2, hi0, hi1, hi2 = self._box
        # ``not v >= lo`` also maps a NaN (impossible with finite weights) to lo
        fuel = lo0 if not fuel >= lo0 else (hi0 if fuel > hi0 else fuel)
        soi = lo1 if not soi >= lo1 else (hi1 if soi > hi1 else soi)
        vgt = lo2 if not vgt >= lo2 else (hi2 if vgt > hi2 else vgt)
        # Command.__init__ of a frozen dataclass costs ~1.5 µs (object.__setattr__
        # per field); filling __dict__ of a bare instance gives an equal object.
        cmd = _new(Command)
        cmd.__dict__.update(
            fuel_mg=fuel,
            soi_deg_atdc=soi,
            vgt_pct_open=vgt,
            diagnostics={"solve_time_ms": (_perf_counter() - t0) * 1e3},
        )
        return cmd

    # ------------------------------------------------------------ FMU state
    def get_state(self) -> dict[str, list[float]]:
        """A JSON-serialisable copy of the LSTM state (h, c)."""
        return {"h": self._h.tolist(), "c": self._c.tolist()}

    def set_state(self, state: Mapping[str, list[float]]) -> None:
        """Restore a state from :meth:`get_state` (validated before it is applied)."""
        try:
            h = np.asarray(state["h"], dtype=np.float64)
            c = np.asarray(state["c"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"bad imitation controller state: {e}") from e
        if h.shape != (self.n_hidden,) or c.shape != (self.n_hidden,):
            raise ValueError(
                f"state shapes {h.shape}, {c.shape} do not match hidden size {self.n_hidden}"
            )
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(c))):
            raise ValueError("state holds non-finite values")
        self._h[:] = h
        self._c[:] = c

"""Export: the arrays the numpy core reads, the safetensors file with its JSON sidecar
(architecture, normalisation, constraint box, provenance, accuracy, gaps), and the numpy
core built from a trained network. No torch import: the model is only read."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers_fmu.imitation import INPUT_FEATURES, OUTPUT_FEATURES, ImitationController
from fmu_common.signals import CONSTRAINTS, SIGNALS

from .dataset import Normalisation

if TYPE_CHECKING:
    from .network import ImitationNet


def weight_arrays(model: ImitationNet, norm: Normalisation) -> dict[str, np.ndarray]:
    """The arrays the numpy core reads (torch state_dict names + normalisation)."""
    arrays = {k: v.detach().cpu().float().numpy().copy() for k, v in model.state_dict().items()}
    arrays.update(
        {
            "norm.in_mean": np.asarray(norm.in_mean, np.float64),
            "norm.in_std": np.asarray(norm.in_std, np.float64),
            "norm.out_mean": np.asarray(norm.out_mean, np.float64),
            "norm.out_std": np.asarray(norm.out_std, np.float64),
        }
    )
    return arrays


BOUNDS = {k: CONSTRAINTS[k] for k in OUTPUT_FEATURES}
#: Physical ranges of the network inputs, from the signal table (the error spans
#: reference range minus torque range); the core clips measurements to them.
INPUT_RANGES = {
    "torque_Nm": (SIGNALS["torque_Nm"].lo, SIGNALS["torque_Nm"].hi),
    "torque_error_Nm": (SIGNALS["torque_ref_Nm"].lo - SIGNALS["torque_Nm"].hi,
                        SIGNALS["torque_ref_Nm"].hi - SIGNALS["torque_Nm"].lo),
    "nox_ppm": (SIGNALS["nox_ppm"].lo, SIGNALS["nox_ppm"].hi),
    "p_man_kPa": (SIGNALS["p_man_kPa"].lo, SIGNALS["p_man_kPa"].hi),
    "speed_rpm": (SIGNALS["speed_rpm"].lo, SIGNALS["speed_rpm"].hi),
}


def canonical_header(path: Path) -> None:
    """Rewrite a safetensors file's JSON header with its keys sorted, at the same length (the tensors'
    offsets count from the header's end). The library writes its header in a hash-map order that changes
    from process to process: the same network gave other bytes in every run."""
    raw = Path(path).read_bytes()
    n = int.from_bytes(raw[:8], "little")
    text = json.dumps(json.loads(raw[8 : 8 + n]), sort_keys=True, separators=(",", ":")).encode()
    if len(text) > n:
        raise ValueError(f"{path}: its header does not fit its own length when sorted")
    Path(path).write_bytes(raw[:8] + text + b" " * (n - len(text)) + raw[8 + n :])


def export_weights(model: ImitationNet, norm: Normalisation, path: Path, info: dict[str, Any]) -> Path:
    """Write ``path`` (safetensors) and ``path.with_suffix('.json')`` (sidecar)."""
    from safetensors.numpy import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"activation": model.activation, "bounds": json.dumps(BOUNDS),
            "input_ranges": json.dumps(INPUT_RANGES), "format": "imitation_lstm/1"}
    save_file(weight_arrays(model, norm), str(path), metadata=meta)
    canonical_header(path)
    side = {
        "format": "imitation_lstm/1",
        "weights_file": path.name,
        "architecture": {
            "layers": [
                f"fc1 Linear({len(INPUT_FEATURES)}, {model.fc1.out_features}) + {model.activation}",
                f"lstm LSTM({model.lstm.input_size}, {model.lstm.hidden_size}) (PyTorch gate order i,f,g,o)",
                f"fc3 Linear({model.fc3.in_features}, {model.fc3.out_features}) + {model.activation}",
                f"fc4 Linear({model.fc4.in_features}, {len(OUTPUT_FEATURES)})",
            ],
            "activation": model.activation,
            "hidden": model.lstm.hidden_size,
            "inputs": list(INPUT_FEATURES),
            "input_definition": "torque_error_Nm = torque_ref_Nm - torque_Nm",
            "outputs": list(OUTPUT_FEATURES),
            "state": "LSTM (h, c) carried across cycles, zero at reset",
        },
        "normalisation": {
            "in_mean": norm.in_mean.tolist(),
            "in_std": norm.in_std.tolist(),
            "out_mean": norm.out_mean.tolist(),
            "out_std": norm.out_std.tolist(),
            "rule": "x_n = (x - in_mean)/in_std; y = y_n*out_std + out_mean",
        },
        "bounds": BOUNDS,
        "input_ranges": INPUT_RANGES,
        **info,
    }
    path.with_suffix(".json").write_text(json.dumps(side, indent=1, default=json_default))
    return path


def json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def core_from(model: ImitationNet, norm: Normalisation) -> ImitationController:
    """The numpy core (the FMU's) with the weights of ``model``."""
    return ImitationController(weight_arrays(model, norm), activation=model.activation, bounds=BOUNDS,
                               input_ranges=INPUT_RANGES)

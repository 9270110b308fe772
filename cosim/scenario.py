"""Scenarios as data: a small TOML or JSON file loaded into a frozen dataclass.

A scenario names the FMUs (instance name, FMU file or project FMU name,
parameters) in **step order**, the connections between their variables
(``"src_instance.var" -> "dst_instance.var"``), the generated signals
(speed profile, torque reference, excitation) with their destinations, the
number of engine cycles and the seed. Example (``cosim/scenarios/bm_1500.toml``)::

    name = "bm_1500"
    n_cycles = 1200
    seed = 1
    fmus = [
      { name = "ctrl",  path = "BenchmarkECU" },
      { name = "plant", path = "EnginePlant", parameters = { noise_on = false } },
    ]
    connections = [["plant.torque_Nm", "ctrl.torque_Nm"], ["ctrl.fuel_mg", "plant.fuel_mg"]]
    [signals.speed_rpm]
    kind = "constant"
    value = 1500.0
    to = ["plant.speed_rpm", "ctrl.speed_rpm"]

Signal kinds: ``constant`` (value), ``random_steps`` (lo, hi, hold_min,
hold_max, optional seed and initial), ``random_ramps`` (the same plus ramp_min,
ramp_max: holds joined by linear ramps, a speed trace), ``ramp`` (start, stop), ``file``
(path, column). A signal without its own seed gets one derived from the
scenario seed and its name, so the scenario seed alone fixes the run.
"""

from __future__ import annotations

import json
import tomllib
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import signals_gen


@dataclass(frozen=True)
class FmuRef:
    """One FMU instance in a scenario."""

    name: str  #: instance name, used in connections ("plant.torque_Nm")
    path: str  #: a project FMU name (built on demand, e.g. "EnginePlant") or a path to any .fmu
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SignalSpec:
    """A generated signal, one value per engine cycle, and where it goes."""

    name: str
    kind: str
    to: tuple[str, ...]
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """Everything one closed-loop (or open-loop) run needs."""

    name: str
    n_cycles: int
    seed: int
    fmus: tuple[FmuRef, ...]
    connections: tuple[tuple[str, str], ...] = ()
    signals: tuple[SignalSpec, ...] = ()
    t0_s: float = 0.0
    description: str = ""
    #: "gauss-seidel" (FMUs in turn, each reading the latest outputs) or "jacobi" (all read
    #: the outputs of the previous cycle, then all step); see cosim.master
    ordering: str = "gauss-seidel"

    def __post_init__(self) -> None:
        if self.ordering not in ("gauss-seidel", "jacobi"):
            raise ValueError(f"scenario {self.name}: ordering must be 'gauss-seidel' or 'jacobi', got {self.ordering!r}")
        if self.n_cycles <= 0:
            raise ValueError(f"scenario {self.name}: n_cycles must be positive, got {self.n_cycles}")
        names = [f.name for f in self.fmus]
        if len(set(names)) != len(names):
            raise ValueError(f"scenario {self.name}: duplicate FMU instance names {names}")
        if not any(s.name == "speed_rpm" for s in self.signals):
            raise ValueError(f"scenario {self.name}: a 'speed_rpm' signal is required (it sets the step 120/n)")
        for src, dst in self.connections:
            for end in (src, dst):
                inst = end.split(".", 1)[0]
                if "." not in end or inst not in names:
                    raise ValueError(f"scenario {self.name}: connection end {end!r} names no FMU instance of {names}")
        for s in self.signals:
            for dst in s.to:
                if dst.split(".", 1)[0] not in names:
                    raise ValueError(f"scenario {self.name}: signal {s.name} goes to {dst!r}, not an FMU of {names}")

    # ---------------------------------------------------------------- signals
    def signal_seed(self, spec: SignalSpec) -> int:
        """Seed of a generated signal: its own, or derived from the scenario seed and its name."""
        if "seed" in spec.args:
            return int(spec.args["seed"])
        return int(np.random.SeedSequence([self.seed, zlib.crc32(spec.name.encode())]).generate_state(1)[0])

    def generate(self, spec: SignalSpec) -> np.ndarray:
        """The values of one generated signal over the run."""
        a, n = spec.args, self.n_cycles
        if spec.kind == "constant":
            return np.full(n, float(a["value"]))
        if spec.kind == "random_steps":
            return signals_gen.random_steps(
                n, self.signal_seed(spec), float(a["lo"]), float(a["hi"]), int(a["hold_min"]),
                int(a["hold_max"]), None if a.get("initial") is None else float(a["initial"]),
            )
        if spec.kind == "random_ramps":
            return signals_gen.random_ramps(
                n, self.signal_seed(spec), float(a["lo"]), float(a["hi"]), int(a["hold_min"]),
                int(a["hold_max"]), int(a["ramp_min"]), int(a["ramp_max"]),
                None if a.get("initial") is None else float(a["initial"]),
            )
        if spec.kind == "ramp":
            return signals_gen.ramp(n, float(a["start"]), float(a["stop"]))
        if spec.kind == "file":
            return signals_gen.from_file(a["path"], a["column"], n)
        raise ValueError(f"signal {spec.name}: unknown kind {spec.kind!r} (constant, random_steps, random_ramps, ramp, file)")

    # ---------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["signals"] = {s.name: {"kind": s.kind, "to": list(s.to), **s.args} for s in self.signals}
        d["connections"] = [list(c) for c in self.connections]
        return d

    def write(self, path: str | Path) -> None:
        """Write the scenario as JSON (loadable by :func:`load_scenario`)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, sort_keys=False))


def scenario_from_dict(d: dict[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from the plain dict a TOML/JSON file holds."""
    known = {"name", "n_cycles", "seed", "fmus", "connections", "signals", "t0_s", "description", "ordering"}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"scenario: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    try:
        fmus = tuple(FmuRef(f["name"], str(f["path"]), dict(f.get("parameters", {}))) for f in d["fmus"])
        signals = []
        for name, s in dict(d.get("signals", {})).items():
            s = dict(s)
            kind, to = s.pop("kind"), s.pop("to")
            signals.append(SignalSpec(name, kind, tuple(to), s))
        return Scenario(
            name=str(d["name"]), n_cycles=int(d["n_cycles"]), seed=int(d["seed"]), fmus=fmus,
            connections=tuple((str(a), str(b)) for a, b in d.get("connections", [])),
            signals=tuple(signals), t0_s=float(d.get("t0_s", 0.0)), description=str(d.get("description", "")),
            ordering=str(d.get("ordering", "gauss-seidel")),
        )
    except KeyError as exc:
        raise ValueError(f"scenario: missing required key {exc}") from exc


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario from a ``.toml`` or ``.json`` file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"scenario file {path} does not exist")
    text = path.read_text()
    d = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    return scenario_from_dict(d)


CONTROLLER_WIRING: tuple[tuple[str, str], ...] = (
    ("plant.torque_Nm", "ctrl.torque_Nm"),
    ("plant.p_man_kPa", "ctrl.p_man_kPa"),
    ("plant.nox_ppm", "ctrl.nox_ppm"),
    ("ctrl.fuel_mg", "plant.fuel_mg"),
    ("ctrl.soi_deg_atdc", "plant.soi_deg_atdc"),
    ("ctrl.vgt_pct_open", "plant.vgt_pct_open"),
)


#: The transient speed trace of the full-range comparison (issue 16): random holds over
#: 1000-2400 rpm, 150-400 cycles each, joined by ramps of 50-250 cycles.
TRANSIENT_SPEED: dict[str, Any] = {"kind": "random_ramps", "lo": 1000.0, "hi": 2400.0, "hold_min": 150,
                                   "hold_max": 400, "ramp_min": 50, "ramp_max": 250}


def closed_loop(
    controller: str,
    speed_rpm: float | dict[str, Any],
    n_cycles: int,
    seed: int,
    torque_lo_Nm: float = 60.0,
    torque_hi_Nm: float = 350.0,
    hold_min: int = 60,
    hold_max: int = 160,
    plant_parameters: dict[str, Any] | None = None,
    controller_parameters: dict[str, Any] | None = None,
    name: str | None = None,
    plant: str = "EnginePlant",
) -> Scenario:
    """A controller FMU + EnginePlant.fmu at constant speed on a random step torque
    reference (the paper's closed-loop test), wired by the shared controller interface.

    ``speed_rpm`` a number (constant speed) or a generated speed signal's arguments with
    its ``kind`` (e.g. :data:`TRANSIENT_SPEED`)."""
    if isinstance(speed_rpm, dict):
        sargs = dict(speed_rpm)
        speed = SignalSpec("speed_rpm", str(sargs.pop("kind")), ("plant.speed_rpm", "ctrl.speed_rpm"), sargs)
        tag = "transient"
    else:
        speed = SignalSpec("speed_rpm", "constant", ("plant.speed_rpm", "ctrl.speed_rpm"), {"value": float(speed_rpm)})
        tag = f"{int(speed_rpm)}rpm"
    return Scenario(
        name=name or f"{controller}_{tag}_seed{seed}",
        n_cycles=n_cycles,
        seed=seed,
        fmus=(
            FmuRef("ctrl", controller, dict(controller_parameters or {})),
            FmuRef("plant", plant, dict(plant_parameters or {})),
        ),
        connections=CONTROLLER_WIRING,
        signals=(
            speed,
            SignalSpec("torque_ref_Nm", "random_steps", ("ctrl.torque_ref_Nm",),
                       {"lo": torque_lo_Nm, "hi": torque_hi_Nm, "hold_min": hold_min, "hold_max": hold_max}),
        ),
    )

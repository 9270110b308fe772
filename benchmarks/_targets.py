"""``--check`` for the benchmark scripts: each stated target as a figure against a limit.

A script adds the options with :func:`add_check_options`, builds its
:class:`Target` list from the figures it has measured and ends with
:func:`verdict`. Without ``--check`` nothing is printed and the exit status is 0
(the default output of every script is unchanged); with ``--check`` one line per
target is printed and the exit status is 1 when any target is missed.

``--target-scale S`` tightens (S < 1) or loosens (S > 1) every target: upper
limits are multiplied by S, lower limits divided by S. It exists so that a test
can show that the check can fail (``--target-scale 1e-9`` makes every target
impossible) and pass (``1e9``) without depending on how loaded the machine is.

``--docs`` (added with the others) also writes the script's figures, machine and load to
``docs/generated/bench_<name>.md`` (``_report.py``), from :func:`verdict`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

if str(Path(__file__).resolve().parent) not in sys.path:  # _report beside this file, however it is loaded
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import _report  # noqa: E402


@dataclass(frozen=True)
class Target:
    """A measured figure and the limit its target puts on it."""

    name: str  #: what is measured, e.g. "EngineModel.step wall median"
    value: float  #: the measured figure
    limit: float  #: the target's limit (as stated: README, issue or script docstring)
    unit: str
    upper: bool = True  #: True: value <= limit; False: value >= limit
    basis: str = ""  #: over what the figure is taken, e.g. "median of 20000 cycles"
    valid: bool = True  #: False: the figure is not a measurement (e.g. a negative time difference)

    def scaled_limit(self, scale: float) -> float:
        return self.limit * scale if self.upper else self.limit / scale

    def met(self, scale: float = 1.0) -> bool:
        lim = self.scaled_limit(scale)
        return self.valid and (self.value <= lim if self.upper else self.value >= lim)


def add_check_options(ap: argparse.ArgumentParser) -> None:
    """Add ``--check`` and ``--target-scale`` to a benchmark's parser."""
    ap.add_argument("--check", action="store_true",
                    help="check the stated targets; exit status 1 when one is missed")
    ap.add_argument("--target-scale", type=float, default=1.0,
                    help="with --check: multiply upper limits by this and divide lower limits by it "
                         "(< 1 tightens every target; default 1, the stated targets)")
    _report.add_docs_option(ap)


def verdict(targets: list[Target], args: argparse.Namespace) -> int:
    """Exit status of a benchmark: 0 without ``--check``; with it, print each target's line
    and return 1 when any is missed or none was measured (0 when all are met). With ``--docs``
    the figures also go to ``docs/generated/bench_<script>.md``."""
    _report.write_report(Path(sys.argv[0]).stem.removeprefix("bench_"), args, targets,
                         float(getattr(args, "target_scale", 1.0) or 1.0))
    if not getattr(args, "check", False):
        return 0
    scale = float(args.target_scale)
    if not scale > 0.0:
        raise SystemExit("--target-scale must be > 0")
    if not targets:
        print("check: no figure to check against a target (nothing measured that has one): MISSED")
        return 1
    missed = 0
    for t in targets:
        ok = t.met(scale)
        missed += not ok
        op = "<=" if t.upper else ">="
        basis = f", {t.basis}" if t.basis else ""
        print(f"check: {t.name} {t.value:.4g} {t.unit} (target {op} {t.scaled_limit(scale):.4g} {t.unit}"
              f"{basis}{'' if t.valid else '; not a valid figure'}): {'met' if ok else 'MISSED'}")
    print(f"check: {len(targets) - missed}/{len(targets)} targets met"
          + (f" (target scale {scale:g})" if scale != 1.0 else ""))
    return 1 if missed else 0

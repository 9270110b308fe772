"""Run-time audit: each FMU runs under a Python audit hook on ``open``; every file it opens
must lie in its own unzipped folder or in the Python installation."""

from __future__ import annotations

import os
import sys
from typing import Any

from .common import result_of, run_python

_AUDIT = r"""
import json, os, sys, logging
logging.getLogger("cosim.master").propagate = False
from cosim import master
from fmpy.fmi2 import FMU2Slave
from fmu_common.signals import cycle_time_s
h = cycle_time_s(1500.0)  # one engine cycle at 1500 rpm
insts = [master.FmuInstance(f"audited{i}", p) for i, p in enumerate(sys.argv[1:])]
opened = []
def hook(event, args):
    if event == "open" and args and isinstance(args[0], (str, bytes, os.PathLike)):
        opened.append(os.path.realpath(os.fsdecode(args[0])))
sys.addaudithook(hook)
res = []
for i, inst in enumerate(insts):  # the slave modules are imported; now watch a fresh instance run
    inst.fmu.freeInstance(); inst._alive = False
    opened.clear()
    f = FMU2Slave(guid=inst.md.guid, unzipDirectory=inst._dir, modelIdentifier=inst.md.coSimulation.modelIdentifier,
                  instanceName=f"audited_run{i}")
    f.instantiate(callbacks=master._callbacks(), loggingOn=True)
    f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
    for k in range(5):
        f.doStep(k * h, h)
    s = f.getFMUState(); f.setFMUState(s); f.freeFMUState(s)
    f.terminate(); f.freeInstance()
    res.append({"root": os.path.realpath(inst._dir), "opened": sorted(set(opened))})
print("RESULT " + json.dumps(res), flush=True)  # before the interpreter shuts down
"""


def audit_resource_reads(targets: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Run each FMU (instantiate, initialise, 5 steps, state get/set) with a Python audit hook
    on ``open``: every file opened must lie in the FMU's own unzipped folder or in the Python
    installation (modules being imported)."""
    allowed = {os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    out: dict[str, Any] = {}
    built = {n: t["path"] for n, t in targets.items() if "path" in t}
    r = run_python(["-c", _AUDIT, *built.values()], timeout=600)
    results = result_of(r.stdout)
    if results is None:
        return {n: {"error": f"rc {r.returncode}: {r.stderr[-500:]}", "outside": ["?"], "exit_returncode": r.returncode}
                for n in built}
    for name, res in zip(built, results, strict=True):
        outside = [p for p in res["opened"]
                   if not (p.startswith(res["root"] + os.sep) or any(p.startswith(a + os.sep) for a in allowed)
                           or p.startswith(("/proc/", "/dev/", "/sys/")))]
        data = [p for p in res["opened"] if p.startswith(res["root"] + os.sep) and not p.endswith((".py", ".pyc"))]
        out[name] = {"files_opened": len(res["opened"]), "fmu_data_files": [os.path.relpath(p, res["root"])
                                                                           for p in data], "outside": outside,
                     # the process loaded all FMUs; a crash after RESULT happened at interpreter exit
                     "exit_returncode": r.returncode,
                     "exit_stderr_tail": r.stderr.strip().splitlines()[-1][:200] if r.returncode and r.stderr else ""}
    return out

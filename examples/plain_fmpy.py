"""Load one of our FMUs in plain fmpy, without this project installed: only fmpy (and numpy) are
imported. Steps EnginePlantNative.fmu (FMI 2.0, or its FMI 3.0 twin EnginePlantNative_fmi3.fmu) at
1500 rpm with a fuel step and prints the torque.

    python -m cosim build EnginePlantNative        # once, with the project (or take the FMU from a colleague)
    python examples/plain_fmpy.py build/fmus/EnginePlantNative.fmu [--cycles N]
"""

from __future__ import annotations

import argparse

import numpy as np
from fmpy import simulate_fmu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmu", help="path of EnginePlantNative.fmu, EnginePlantNative_fmi3.fmu or EnginePlant.fmu")
    ap.add_argument("--cycles", type=int, default=100)
    args = ap.parse_args()

    cycle_s = 120.0 / 1500.0  # one engine cycle at 1500 rpm is one communication step
    half = args.cycles // 2 * cycle_s
    rows = [(0.0, 30.0), (half, 30.0), (half, 50.0), (args.cycles * cycle_s, 50.0)]  # a fuel step half way
    signals = np.array(rows, dtype=[("time", float), ("fuel_mg", float)])
    res = simulate_fmu(args.fmu, stop_time=args.cycles * cycle_s, step_size=cycle_s, output_interval=cycle_s,
                       start_values={"speed_rpm": 1500.0, "soi_deg_atdc": 0.0, "vgt_pct_open": 80.0}, input=signals,
                       output=["torque_Nm", "p_man_kPa", "nox_ppm"])
    for row in res[:: max(1, len(res) // 10)]:
        print(f"t {row['time']:6.2f} s  torque {row['torque_Nm']:7.2f} N*m  P_man {row['p_man_kPa']:6.1f} kPa  "
              f"NOx {row['nox_ppm']:6.1f} ppm")


if __name__ == "__main__":
    main()

"""The torque-commanded drive (CiA 402 CST) against the voltage drive, by measurement.

    python tests/bench/bench_torque_drive.py [--quick]

1. The current loop's lag: its phase and equivalent delay at 1, 5, 10 Hz for the parameter
   file's bandwidth, beside the one-period transport delay.
2. The motor torque each rated scenario takes: peak K_d |U_d| of the shipped voltage GWO-STSMC,
   against the torque drive's T_m_max (a scenario needing more trips the torque drive).
3. The rated 1 Hz sine, IAE: the voltage drive's shipped files; the torque drive with the same
   gains in its units (x K_d) at several current-loop bandwidths, the controller leading the
   command by the lag (its model's bandwidth) or not (a model with no lag); and the shipped
   torque files (elsd/data/gains/motor_torque/). docs/model.md §16 has the figures.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from elsd.gains import DEFAULT_GAIN_FILES, default_gain_path, load_gain_file
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from plant_emulator.params import MOTOR_TORQUE, load_params

RATED = ("rated-sine-1hz", "rated-sine-5hz", "rated-sine-10hz", "rated-chirp", "rated-step", "rated-random")


def torque_units(gains: dict, k_d: float) -> dict:
    """A voltage drive's gains for the torque drive: every gain but the surface's q times K_d."""
    return {k: v * (1.0 if k == "q" else k_d) for k, v in gains.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="the shipped bandwidth only in part 3")
    args = ap.parse_args()
    P = load_params()
    tau = P.command_lag_s(MOTOR_TORQUE)
    print(f"1. current loop {P.bandwidth:g} Hz: tau = {tau * 1e3:.4f} ms")
    for f in (1, 5, 10):
        print(f"   {f:>2} Hz: lag phase {math.degrees(math.atan(f / P.bandwidth)):.4f} deg, "
              f"amplitude {1 / math.hypot(1, f / P.bandwidth):.8f}; one 1 ms period of transport delay: "
              f"{360 * f * 1e-3:.2f} deg")

    stsmc = load_gain_file(default_gain_path("stsmc_gwo"))
    print(f"2. peak motor torque of the shipped voltage GWO-STSMC (T_m_max of the torque drive {P.T_m_max:g} N*m)")
    for name in RATED:
        run = simulate_fast(SimSetup(get_scenario(name), P, options=stsmc.options), "stsmc", stsmc.gains)
        print(f"   {name:16s} {P.K_d * np.max(np.abs(run.command)):7.1f} N*m")

    print("3. rated-sine-1hz, IAE [N*m*s]")
    sc = get_scenario("rated-sine-1hz")
    for name in DEFAULT_GAIN_FILES:
        gf = load_gain_file(default_gain_path(name))
        volt = simulate_fast(SimSetup(sc, P, options=gf.options), gf.controller, gf.gains).cost
        print(f"   {name}: voltage drive {volt:.4g}")
        gains = torque_units(gf.gains, P.K_d)
        for bw in (P.bandwidth,) if args.quick else (300.0, P.bandwidth, 3000.0, 1e4, 1e5):
            plant = replace(P, bandwidth=bw)
            led = SimSetup(sc, plant, options=gf.options, command=MOTOR_TORQUE)
            unled = replace(led, model=replace(plant, bandwidth=1e12))      # the controller knows no lag
            a = simulate_fast(led, gf.controller, gains).cost
            b = simulate_fast(unled, gf.controller, gains).cost
            print(f"     torque drive {bw:>7g} Hz, gains x K_d: lead {a:.4g} ({a / volt - 1:+.1%}), "
                  f"no lead {b:.4g} ({b / volt - 1:+.1%})")
        path = default_gain_path(name, command=MOTOR_TORQUE)
        if path.exists():
            own = load_gain_file(path, expect_command=MOTOR_TORQUE)
            cost = simulate_fast(SimSetup(sc, P, options=own.options, command=MOTOR_TORQUE), own.controller,
                                 own.gains).cost
            print(f"     torque drive {P.bandwidth:>7g} Hz, shipped motor_torque/{name}.yaml: {cost:.4g} "
                  f"({cost / volt - 1:+.1%})")


if __name__ == "__main__":
    main()

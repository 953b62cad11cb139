"""The loading response at the motor's speed-rating limit, with the full rated amplitude.

    python tests/bench/bench_rating_limit.py [--gains-dir DIR] [--hz F1,F2,...]

A 0.5 rad actuator sine under gradient loading (C = 200 N.m/rad) keeps the motor within its
rating only up to f_limit = speed_max / (N 2 pi 0.5 (1 + C/K_s)) = 11.37 Hz (docs/model.md
section 6); `elsd experiment bandwidth` reduces the amplitude from 0.9 f_limit up. This bench
runs the full 0.5 rad at 0.9 f_limit and at f_limit itself, each gain file (its own switches)
on the nominal plant and every corner, protections on, with the bandwidth experiment's
measurement (elsd.experiments.frequency_point: sine fits after the fade-in and 1.5 s): the
amplitude error, the phase lag, the dual-ten verdict, the peak motor speed over the run, or
the trip (`--hz`: other frequencies, same amplitude). docs/results.md, "Targets of issue 11",
has the table.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from elsd.experiments import configured, display, frequency_point
from elsd.gains import DEFAULT_GAIN_FILES, default_gain_path, load_gain_file
from elsd.sim.corners import corners
from elsd.sim.engine import SimSetup
from elsd.scenario import RATED_AMPLITUDE_RAD, RATED_RAMP_S, rated_sine, speed_limited_amplitude
from plant_emulator.params import load_params

SETTLE_S, MEASURE_S = 1.5, 2.0          # as elsd experiment bandwidth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gains-dir", type=Path, default=None, help="default: the shipped files")
    ap.add_argument("--hz", default=None, help="frequencies, comma-separated (default: 0.9 x and 1 x the limit)")
    args = ap.parse_args()
    params = load_params()
    limit_hz = speed_limited_amplitude(params, 1.0) / RATED_AMPLITUDE_RAD
    print(f"full-amplitude limit {limit_hz:.2f} Hz (speed rating {params.speed_max:g} rad/s)")
    print("| f | controller | plant | amplitude error | phase lag | dual-ten | max motor speed |")
    print("|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    freqs = [float(x) for x in args.hz.split(",")] if args.hz else [0.9 * limit_hz, limit_hz]
    for f in freqs:
        for name in DEFAULT_GAIN_FILES:
            path = args.gains_dir / f"{name}.yaml" if args.gains_dir else default_gain_path(name)
            gf = load_gain_file(path)
            entry = (gf.controller, gf.gains, gf.options)
            for plant_name, plant in corners(params).items():
                scenario = rated_sine(f, RATED_AMPLITUDE_RAD, RATED_RAMP_S + SETTLE_S + MEASURE_S)
                setup = SimSetup(scenario, params, gf.period_s).on(plant)
                p = frequency_point(*configured(setup, entry), f, MEASURE_S)
                cells = ([f"tripped: {p['tripped']} at {p['trip_time_s']:.3f} s", "-", "-", "-"]
                         if "tripped" in p else
                         [f"{p['amplitude_error_pct']:+.2f} %", f"{-p['phase_deg']:+.2f}°",
                          "yes" if p["dual_ten"] else "no", f"{p['max_motor_speed_rad_s']:,.0f} rad/s"])
                print(f"| {f:.4g} Hz | {display(name)} | {plant_name} | " + " | ".join(cells) + " |")
    print(f"wall {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()

"""The loading motor's ratings on the rated scenarios with the shipped gain files (issue 19):
for every shipped file (DBC: robust and nominal; CiA 402: motor_torque) on every closed-loop
rated scenario, the offline engine with the protections on (the motor's current limit T_m_max
on both drives and the I2t monitor of T_m_nominal, docs/model.md section 15): how the run ended,
the peak and RMS of the commanded motor torque up to there, the share of periods at the current
limit, and the I2t state's peak as a fraction of its threshold T_m_nominal^2.

    python tests/bench/bench_motor_ratings.py [--duration S] [--scenario NAME ...]

--duration replaces every scenario's length (e.g. 20 s: the dense verification's runs).
Costs about 10 s on this 2-core machine for the default lengths.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import SCENARIOS, get_scenario
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import ARMATURE_VOLTAGE, MOTOR_TORQUE, load_params

FILES = [(f"{name}{label}", name, nominal, command)
         for command, variants in ((ARMATURE_VOLTAGE, ((False, ""), (True, " (nominal)"))),
                                   (MOTOR_TORQUE, ((False, " (cia402)"),)))
         for nominal, label in variants
         for name in ("stsmc_gwo", "pid_gwo", "pid_zn")
         if not (nominal and name == "pid_zn")]


def i2t_peak(motor_torque: np.ndarray, dt: float, tau: float) -> float:
    """The largest I2t state (N*m^2) of a motor torque sequence applied one period late."""
    a = -np.expm1(-dt / tau)
    s = peak = 0.0
    for t in np.concatenate(([0.0], motor_torque[:-1])):
        s += a * (t * t - s)
        peak = max(peak, s)
    return peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--scenario", action="append", default=None)
    args = ap.parse_args()
    p = load_params()
    names = args.scenario or sorted(n for n, s in SCENARIOS.items()
                                    if "rated" in s.tags and s.limits and s.loading_enabled)
    print(f"current limit T_m_max {p.T_m_max:g} N*m (DBC command limit {p.command_limit():g} V); "
          f"I2t: T_m_nominal {p.T_m_nominal:g} N*m, tau {p.thermal_tau_s:g} s")
    print("| gain file | scenario | length | ended | peak T_m [N.m] | RMS T_m [N.m] | at T_m_max | I2t peak / T_nom^2 |")
    print("|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for label, name, nominal, command in FILES:
        gf = load_gain_file(default_gain_path(name, nominal, command=command))
        for scenario in names:
            sc = get_scenario(scenario)
            if args.duration is not None:
                sc = sc.with_(duration_s=args.duration)
            setup = SimSetup(sc, p, dt=gf.period_s, options=gf.options, command=command)
            run = simulate_fast(setup, gf.controller, gf.gains)
            tm = run.command * p.motor_torque_per_unit(command)
            ended = f"{run.trip_name} at {run.t[-1]:.2f} s" if run.tripped else "ran"
            at_limit = np.mean(np.abs(run.command) >= setup.u_max * (1 - 1e-9))
            ratio = i2t_peak(tm, setup.dt, p.thermal_tau_s) / p.T_m_nominal ** 2
            print(f"| {label} | {scenario} | {sc.duration_s:g} s | {ended} | {np.max(np.abs(tm)):.1f} | "
                  f"{np.sqrt(np.mean(tm ** 2)):.1f} | {100 * at_limit:.2f} % | {ratio:.2f} |", flush=True)
    print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()

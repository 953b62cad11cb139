"""Motion compensation sources and the disturbance observer, compared by measurement.

    python tests/bench/bench_compensation.py [--quick] [--gains stsmc_gwo,pid_gwo,pid_zn] [--kappa-fixed]

For each shipped gain file, each compensation source (none, the profile's references, the
encoder through the differentiator, the encoder + actuator model) with the observer off and
on (on: with the feed-forward's gain adapted), on the rated sines at 1, 5 and 10 Hz, on the nominal plant and on the corners J_d, K_s, K_d
x0.7 / x1.3 and J_a x1.3 (the controller keeps its nominal model): IAE over the run, max |e|
over the run and after the first second (the start-up transient: the profile starts with the
actuator's full speed), and the dual-ten figures, amplitude error and phase lag of T against
T_ref from a sine fit over the last half of the run. docs/model.md, "Motion compensation:
the measurement", has the table and the choice it made. --kappa-fixed: the feed-forward's gain
not adapted (kappa = 0: the fixed feed-forward of the nominal model, the observer taking the
rest), to measure what kappa's adaptation buys (docs/model.md section 13).
"""
from __future__ import annotations

import argparse
import math
import time
import numpy as np

from elsd.control import ControlOptions, Controller, actuator_model
from elsd.gains import default_gain_path, load_gain_file
from elsd.reference import Hold
from elsd.sim.corners import corners
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import SIG_T_REF, get_scenario
from plant_emulator.params import load_params

FREQUENCIES_HZ = (1, 5, 10)
SOURCES = ("none", "reference", "encoder", "model")
OBSERVER_BANDWIDTH_HZ = 50.0
DURATION_S = 6.0
SETTLED_S = 1.0


def sine_fit(t, y, f_hz):
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    a, b, _ = np.linalg.lstsq(basis, y, rcond=None)[0]
    return math.hypot(a, b), math.atan2(b, a)


def measure(setup: SimSetup, controller: str, gains, f_hz: float) -> dict:
    run = simulate_fast(setup, controller, gains)
    if run.tripped or not math.isfinite(run.cost):
        return {"iae": math.inf, "max": math.inf, "max_settled": math.inf, "amp": math.inf,
                "lag": math.inf, "trip": run.trip_name}
    tail = run.t >= run.t[-1] / 2
    amp_t, ph_t = sine_fit(run.t[tail], run.torque[tail], f_hz)
    amp_r, ph_r = sine_fit(run.t[tail], run.sig[SIG_T_REF][tail], f_hz)
    lag = math.degrees(math.remainder(ph_r - ph_t, 2 * math.pi))
    err = np.abs(run.error)
    return {"iae": run.cost, "max": err.max(), "max_settled": err[run.t >= SETTLED_S].max(),
            "amp": 100 * (amp_t / amp_r - 1), "lag": lag}


def dual_ten(m: dict) -> bool:
    return abs(m["amp"]) <= 10.0 and abs(m["lag"]) <= 10.0


def feed_forward_alone(nominal) -> None:
    """The feed-forward with every feedback gain at zero and T_ref = 0: the torque the actuator's
    motion still puts on the shaft (peak after the first second). Protections off: without the
    feed-forward the twist passes the 150 N.m torque limit."""
    zero = {"Kp": 0.0, "Ki": 0.0, "Kd": 0.0}
    print("feed-forward alone (PID gains 0, T_ref = 0): peak |T| after 1 s, N.m")
    print("| friction | f | " + " | ".join(SOURCES) + " |")
    print("|---|---|" + "---|" * len(SOURCES))
    for friction in (False, True):
        for f in FREQUENCIES_HZ:
            scenario = get_scenario(f"rated-sine-{f}hz").with_(duration_s=3.0, torque=Hold(),
                                                              friction=friction)
            peaks = []
            for source in SOURCES:
                run = simulate_fast(SimSetup(scenario, nominal, options=ControlOptions(source),
                                             protect=False), "pid", zero)
                peaks.append(np.max(np.abs(run.torque[run.t >= 1.0])))
            print(f"| {'on' if friction else 'off'} | {f} Hz | " + " | ".join(f"{p:.3g}" for p in peaks) + " |")


def step_cost(nominal) -> None:
    """What the switches cost the daemon's loop: Controller.step from Python, as _control calls it."""
    gains = load_gain_file(default_gain_path("stsmc_gwo")).gains
    print("Controller.step from Python, median of 5 x 20,000 calls, us:")
    for options in (ControlOptions(), ControlOptions("motion"), ControlOptions("motion", "eso")):
        ctrl = Controller("stsmc", gains, nominal.loading_model(), nominal.U_d_max, 1e-3,
                          options=options, actuator=actuator_model(nominal))
        ctrl.step(0.0, 0.0, 0.0, 0.0)
        times = []
        for _ in range(5):
            start = time.perf_counter_ns()
            for k in range(20_000):
                ctrl.step(1.0, 2.0, 3.0, 4.0, 0.1, 0.2, 0.1, 0.2, 0.1, 0.2, 0.1, 0.2)
            times.append((time.perf_counter_ns() - start) / 20_000 / 1e3)
        print(f"  compensation {options.compensation}, observer {options.observer}: "
              f"{sorted(times)[2]:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gains", default="stsmc_gwo,pid_gwo,pid_zn")
    parser.add_argument("--quick", action="store_true", help="nominal plant only")
    parser.add_argument("--bandwidth", type=float, default=OBSERVER_BANDWIDTH_HZ, help="observer, Hz")
    parser.add_argument("--kappa-fixed", action="store_true",
                        help="no adaptation of the feed-forward's gain (kappa = 0)")
    args = parser.parse_args()
    if args.kappa_fixed:
        import elsd.control
        elsd.control.FF_ADAPTATION_TIME_S = math.inf    # coefficients(): rate dt / inf = 0
    nominal = load_params()
    plants = {"nominal": nominal} if args.quick else corners(nominal)
    start = time.perf_counter()
    step_cost(nominal)
    feed_forward_alone(nominal)
    print(f"rated sines, {DURATION_S:g} s, 1 kHz, one period of transport delay; observer "
          f"{args.bandwidth:g} Hz{'; kappa fixed at 0' if args.kappa_fixed else ''}; 'worst' = worst over "
          f"{len(plants)} plants (controller model nominal)")
    print("| gains | compensation | observer | plant | " + " | ".join(
        f"{f} Hz IAE / max / max after {SETTLED_S:g} s / amp % / lag °" for f in FREQUENCIES_HZ)
        + " | dual-ten |")
    print("|---|---|---|---|" + "---|" * len(FREQUENCIES_HZ) + "---|")
    for name in args.gains.split(","):
        gain_file = load_gain_file(default_gain_path(name))
        for source in SOURCES:
            for observer in ("none", "eso"):
                options = ControlOptions(source, observer, args.bandwidth)
                results = {plant: {} for plant in plants}
                for f in FREQUENCIES_HZ:
                    base = SimSetup(get_scenario(f"rated-sine-{f}hz").with_(duration_s=DURATION_S),
                                    nominal, options=options)
                    for plant, params in plants.items():
                        results[plant][f] = measure(base.on(params), gain_file.controller,
                                                    gain_file.gains, f)
                rows = [("nominal", results["nominal"])]
                if len(plants) > 1:
                    worst = {f: {key: max(abs(results[p][f][key]) for p in plants)
                                 for key in ("iae", "max", "max_settled", "amp", "lag")}
                             for f in FREQUENCIES_HZ}
                    passed = sum(all(dual_ten(results[p][f]) for f in FREQUENCIES_HZ) for p in plants)
                    rows.append((f"worst ({passed}/{len(plants)} pass all)", worst))
                for plant, row in rows:
                    cells = " | ".join(
                        f"{row[f]['iae']:.3g} / {row[f]['max']:.3g} / {row[f]['max_settled']:.3g} / "
                        f"{row[f]['amp']:+.1f} / {row[f]['lag']:+.1f}" for f in FREQUENCIES_HZ)
                    trips = sorted({f"{p} {f} Hz: {results[p][f]['trip']}" for p in plants
                                    for f in FREQUENCIES_HZ if "trip" in results[p][f]}) if plant != "nominal" \
                        else [f"{f} Hz: {row[f]['trip']}" for f in FREQUENCIES_HZ if "trip" in row[f]]
                    if trips:
                        cells += " | tripped: " + "; ".join(trips)
                    ok = all(dual_ten(row[f]) for f in FREQUENCIES_HZ)
                    print(f"| {name} | {source} | {observer} | {plant} | {cells} | "
                          f"{'yes' if ok else 'no'} |", flush=True)
    print(f"wall time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()

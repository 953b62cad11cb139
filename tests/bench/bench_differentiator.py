"""Which estimator of dT/dt should the loading-torque controllers use? A measurement:

    python tests/bench/bench_differentiator.py

prints the errors, delays, implied tracking error and cost per sample of every estimator on every
signal and sensor of tests/support/differentiators.py (which describes them), and the
recommendation.
"""
from __future__ import annotations

import datetime
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))     # `tests` as a package

from elsd.control import DEFAULT_DIFF_BANDWIDTH_HZ  # noqa: E402
from tests.support.differentiators import (  # noqa: E402
    DT, DURATION_S, L_ENVELOPE, Q_STSMC, SENSORS, SVF_BANDWIDTHS_HZ, TRANSIENT_S, cost_us,
    estimators, measure_all, relative_rms, relative_tracking, signals, svf_noise, worst_case,
)


# --- report -----------------------------------------------------------------------------------

def main() -> None:
    ests, sigs = estimators(), signals()
    results = measure_all(ests, sigs)
    costs = {e.name: cost_us(e) for e in ests}
    deployable = [e.name for e in ests if e.deployable]
    default = f"SVF {DEFAULT_DIFF_BANDWIDTH_HZ:.0f} Hz"

    print(f"# Torque differentiator benchmark ({datetime.date.today().isoformat()})\n")
    print(f"dt = {DT * 1e3:g} ms, {DURATION_S:g} s per run, metrics over t >= {TRANSIENT_S:g} s; "
          "derivative errors in N.m/s, delay in ms (n/a: outside the search range, no lock). "
          "Levant L x g: g times the signal's max|T''| ("
          + ", ".join(f"{s.name} {s.lipschitz:.4g}" for s in sigs)
          + f" N.m/s^2); L env: {L_ENVELOPE:.4g} N.m/s^2 for every signal.\n")
    for sensor, per_signal in results.items():
        print(f"## {sensor}\n")
        print("| estimator | " + " | ".join(f"{s.name}: rms / max / delay" for s in sigs)
              + " | mean rms/rms(T') |")
        print("|---|" + "---|" * (len(sigs) + 1))
        for e in ests:
            cells = [f"{m.rms:.3g} / {m.max:.3g} / " + ("n/a" if math.isnan(m.delay_ms)
                                                       else f"{m.delay_ms:+.2f}")
                     for m in (per_signal[s.name][e.name] for s in sigs)]
            print(f"| {e.name} | " + " | ".join(cells)
                  + f" | {relative_rms(per_signal, sigs, e.name):.2e} |")
        print()

    print(f"## Implied STSMC tracking error, q = {Q_STSMC:g}: mean over the signals of "
          "rms(e)/rms(T) in %, e' + q e = derivative error\n")
    print("| estimator | " + " | ".join(SENSORS) + " |")
    print("|---|" + "---|" * len(SENSORS))
    for name in deployable:
        print(f"| {name} | " + " | ".join(f"{100 * relative_tracking(results[sn], sigs, name):.3f}"
                                         for sn in SENSORS) + " |")
    print()

    print("## Cost per sample (median of 31 runs of 200k samples, the update in a compiled loop)\n")
    print("| estimator | us/call |\n|---|---|")
    for name, c in costs.items():
        print(f"| {name} | {c:.4f} |")
    print()

    print("## Recommendation: lowest mean rms derivative error / rms(T') over the four signals\n")
    for sensor, per_signal in results.items():
        score = {e.name: relative_rms(per_signal, sigs, e.name) for e in ests}
        best = min(score, key=score.get)
        best_fixed = min(deployable, key=score.get)
        per_sig = ", ".join(
            f"{s.name}: {min(deployable, key=lambda n: per_signal[s.name][n].rms)}" for s in sigs)
        track = {n: relative_tracking(per_signal, sigs, n) for n in deployable}
        best_track = min(track, key=track.get)
        print(f"- {sensor}: use {best_fixed} ({score[best_fixed]:.2e}; default {default} "
              f"{score[default]:.2e}, backward difference {score['backward difference']:.2e}; "
              f"with L from the signal {best} {score[best]:.2e}); per signal: {per_sig}; "
              f"lowest implied tracking error: {best_track} {100 * track[best_track]:.3f} % "
              f"(default {100 * track[default]:.3f} %)")
    worst = worst_case(results, sigs, deployable)
    robust = min(worst, key=worst.get)
    print(f"- over all sensor conditions (lowest worst-case score): {robust} ({worst[robust]:.2e}; "
          f"default {default} {worst[default]:.2e}, backward difference "
          f"{worst['backward difference']:.2e})")
    print()

    sine_1hz = sigs[0]
    print(f"## Lag against noise in the STSMC on a 100 N.m 1 Hz sine (|T''| = "
          f"{sine_1hz.lipschitz:.0f} N.m/s^2): tracking error e = tau T''/q\n")
    print("| SVF | 2/wf ms | measured delay ms | tau T''/q, q=5 | q=10 | "
          "tau T''/sqrt(q^2+w^2), q=5 | q=10 | rms T' noise at 0.01 N.m | rms e from it, q=5 |")
    print("|---|---|---|---|---|---|---|---|---|")
    w = 2.0 * math.pi
    for bw in SVF_BANDWIDTHS_HZ:
        name = f"SVF {bw:.0f} Hz"
        tau = 2.0 / (2.0 * math.pi * bw)
        lag_err = tau * sine_1hz.lipschitz
        noise, noise_e = svf_noise(bw, 0.01)
        delay = results["clean"][sine_1hz.name][name].delay_ms
        print(f"| {name} | {tau * 1e3:.2f} | {delay:.2f} | "
              f"{lag_err / 5:.2f} | {lag_err / 10:.2f} | {lag_err / math.hypot(5, w):.2f} | "
              f"{lag_err / math.hypot(10, w):.2f} | {noise:.2f} | {noise_e:.4f} |")


if __name__ == "__main__":
    main()

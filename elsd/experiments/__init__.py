"""The thesis' experiments (chapter 5) on our model: extra-torque, compare, step, random.

Each takes the plant parameters, the controllers to compare as {label: (controller, gains)},
the scenario set ("rated" or "thesis") and an output folder, and writes results.json, a
Markdown table (results.md), CSV time series and PNG plots there. Pure of any CLI concern.
The runs apply the bench's protections (elsd/sim/engine.py): a run that trips is reported as
tripped (which protection, when) instead of its metrics; its series end there (NaN after).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from elsd.experiments.output import markdown_table, plot, write_csv, write_json
from elsd.metrics import iae, max_abs, step_info
from elsd.sim.engine import Run, SimSetup, simulate_fast
from elsd.sim.scenario import get_scenario
from plant_emulator.params import PlantParams

FREQUENCIES = (1, 5, 10)
LABELS = {"stsmc_gwo": "GWO-STSMC", "pid_gwo": "GWO-PID", "pid_zn": "ZN-PID"}
Controllers = dict[str, tuple[str, dict]]


def tripped(run: Run) -> dict | None:
    """{"tripped": protection, "trip_time_s": t} for a run the bench would have stopped."""
    if not run.tripped:
        return None
    return {"tripped": run.trip_name, "trip_time_s": float(run.t[-1])}


def tripped_text(entry: dict) -> str:
    return f"tripped: {entry['tripped']} at {entry['trip_time_s']:.3f} s"


def padded(y: np.ndarray, n: int) -> np.ndarray:
    """A series of a run that stopped early, NaN to the full length n."""
    return np.concatenate([y, np.full(n - y.size, np.nan)]) if y.size < n else y


def tracking(run: Run, dt: float) -> dict:
    """IAE and max |e| of a run, or its trip."""
    return tripped(run) or {"iae": iae(run.error, dt), "max_abs_error": max_abs(run.error)}


def extra_torque(params: PlantParams, scenario_set: str, out: Path, dt: float = 1e-3) -> dict:
    """U_d = 0, T_ref = 0: the torque the moving actuator, friction and the unknown disturbance
    put on the shaft. Components are exact differences of runs (they sum to the total at every
    instant): motion = friction off and disturbance off; friction = (friction on) - motion;
    disturbance = (all on) - (friction on, disturbance off)."""
    results, rows = {}, []
    for f in FREQUENCIES:
        base = get_scenario(f"{scenario_set}-extra-{f}hz")
        def torque(**changes):
            return simulate_fast(SimSetup(base.with_(**changes), params, dt), None).torque
        motion = torque(friction=False, disturbance=False)
        with_friction = torque(friction=True, disturbance=False)
        total = torque(friction=True, disturbance=True)
        t = np.arange(total.size) * dt
        parts = {"motion": motion, "friction": with_friction - motion,
                 "disturbance": total - with_friction, "total": total}
        peaks = {k: max_abs(v) for k, v in parts.items()}
        results[str(f)] = {f"{k}_peak_nm": v for k, v in peaks.items()}
        rows.append([f"{f} Hz", peaks["motion"], peaks["friction"], peaks["disturbance"], peaks["total"]])
        write_csv(out / f"extra_torque_{f}hz.csv", {"t_s": t, **{f"{k}_nm": v for k, v in parts.items()}})
        plot(out / f"extra_torque_{f}hz.png", t, parts, f"Extra torque, U_d = 0, {base.description}",
             "shaft torque [N.m]", t_max=3.0)
    table = markdown_table(["frequency", "actuator motion [N.m]", "friction [N.m]",
                            "unknown disturbance [N.m]", "total [N.m]"], rows)
    (out / "results.md").write_text(f"# Extra torque ({scenario_set} set), peak |T|\n\n{table}")
    write_json(out / "results.json", results)
    return results


def compare(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
            dt: float = 1e-3) -> dict:
    """Tables 5.5-5.8: IAE over 10 s and max |e| per controller and frequency, and the
    suppression rate of GWO-STSMC against each PID, 1 - IAE_stsmc / IAE_pid."""
    results: dict = {}
    rows = []
    for f in FREQUENCIES:
        setup = SimSetup(get_scenario(f"{scenario_set}-sine-{f}hz"), params, dt)
        entry, series = {}, {}
        sig = setup.signals()
        n, t, ref = sig.shape[1], np.arange(sig.shape[1]) * dt, sig[2]
        for label, (kind, gains) in controllers.items():
            run = simulate_fast(setup, kind, gains, sig=sig)
            entry[label] = tracking(run, dt)
            series[label] = run
        results[str(f)] = entry
        write_csv(out / f"compare_{f}hz.csv", {"t_s": t, "torque_ref_nm": ref,
                  **{f"torque_{k}_nm": padded(r.torque, n) for k, r in series.items()},
                  **{f"error_{k}_nm": padded(r.error, n) for k, r in series.items()},
                  **{f"command_{k}_v": padded(r.command, n) for k, r in series.items()}})
        plot(out / f"tracking_{f}hz.png", t, {"reference": ref, **{LABELS.get(k, k): padded(r.torque, n) for k, r in series.items()}},
             f"Loading torque tracking, {setup.scenario.description}", "torque [N.m]", t_max=2.0)
        plot(out / f"error_{f}hz.png", t, {LABELS.get(k, k): padded(r.error, n) for k, r in series.items()},
             f"Tracking error, {f} Hz", "error [N.m]", t_max=2.0)
        for label in controllers:
            e = entry[label]
            rows.append([f"{f} Hz", LABELS.get(label, label)]
                        + ([tripped_text(e), "-"] if "tripped" in e else [e["iae"], e["max_abs_error"]]))
    supp_rows = []
    if "stsmc_gwo" in controllers:
        for f in FREQUENCIES:
            e = results[str(f)]
            supp = {other: (1.0 - e["stsmc_gwo"]["iae"] / e[other]["iae"]
                            if "iae" in e["stsmc_gwo"] and "iae" in e[other] else None)
                    for other in ("pid_zn", "pid_gwo") if other in e}
            for other, v in supp.items():
                e["stsmc_gwo"][f"suppression_vs_{other}"] = v
            supp_rows.append([f"{f} Hz"] + ["- (a run tripped)" if v is None else f"{100 * v:.2f} %"
                                            for v in supp.values()])
    text = f"# Controller comparison ({scenario_set} set)\n\n"
    text += markdown_table(["frequency", "controller", "IAE [N.m.s]", "max |e| [N.m]"], rows)
    if supp_rows:
        text += "\nSuppression rate of GWO-STSMC (1 - IAE_STSMC / IAE_other):\n\n"
        text += markdown_table(["frequency", "vs ZN-PID", "vs GWO-PID"], supp_rows)
    (out / "results.md").write_text(text)
    write_json(out / "results.json", results)
    return results


def step(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
         dt: float = 1e-3) -> dict:
    """Table 5.9: 100 N.m step, actuator held; rise time, settling time (2 %), overshoot."""
    setup = SimSetup(get_scenario(f"{scenario_set}-step"), params, dt)
    results, rows, series = {}, [], {}
    sig = setup.signals()
    n = sig.shape[1]
    t = np.arange(n) * dt
    for label, (kind, gains) in controllers.items():
        run = simulate_fast(setup, kind, gains, sig=sig)
        info = tripped(run)
        if info is None:
            info = step_info(run.t, run.torque, 100.0)
            info["iae"] = iae(run.error, dt)
            rows.append([LABELS.get(label, label), info["rise_time_s"], info["settling_time_s"],
                         info["overshoot_pct"]])
        else:
            rows.append([LABELS.get(label, label), tripped_text(info), "-", "-"])
        results[label] = info
        series[label] = run
    write_csv(out / "step.csv", {"t_s": t, **{f"torque_{k}_nm": padded(r.torque, n) for k, r in series.items()}})
    plot(out / "step.png", t, {"reference": np.full_like(t, 100.0), **{LABELS.get(k, k): padded(r.torque, n) for k, r in series.items()}},
         f"Step response, {setup.scenario.description}", "torque [N.m]")
    plot(out / "step_error.png", t, {LABELS.get(k, k): padded(r.error, n) for k, r in series.items()},
         "Step response tracking error", "error [N.m]")
    (out / "results.md").write_text(f"# Step response ({scenario_set} set)\n\n" + markdown_table(
        ["controller", "rise time [s]", "settling time [s]", "overshoot [%]"], rows))
    write_json(out / "results.json", results)
    return results


def random(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
           dt: float = 1e-3) -> dict:
    """Fig. 5.17: band-limited random reference tracking."""
    setup = SimSetup(get_scenario(f"{scenario_set}-random"), params, dt)
    results, rows, series = {}, [], {}
    sig = setup.signals()
    n = sig.shape[1]
    t = np.arange(n) * dt
    for label, (kind, gains) in controllers.items():
        run = simulate_fast(setup, kind, gains, sig=sig)
        e = results[label] = tracking(run, dt)
        series[label] = run
        rows.append([LABELS.get(label, label)]
                    + ([tripped_text(e), "-"] if "tripped" in e else [e["iae"], e["max_abs_error"]]))
    write_csv(out / "random.csv", {"t_s": t, "torque_ref_nm": sig[2],
              **{f"torque_{k}_nm": padded(r.torque, n) for k, r in series.items()}})
    plot(out / "random.png", t, {"reference": sig[2], **{LABELS.get(k, k): padded(r.torque, n) for k, r in series.items()}},
         f"Random reference tracking, {setup.scenario.description}", "torque [N.m]")
    (out / "results.md").write_text(f"# Random reference ({scenario_set} set)\n\n" + markdown_table(
        ["controller", "IAE [N.m.s]", "max |e| [N.m]"], rows))
    write_json(out / "results.json", results)
    return results


EXPERIMENTS = {"extra-torque": extra_torque, "compare": compare, "step": step, "random": random}

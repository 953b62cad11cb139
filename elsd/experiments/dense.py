"""Dense dual-ten verification (issue 19, item 2): `elsd experiment bandwidth --dense`.

The default bandwidth experiment (elsd.experiments.bandwidth) judges each frequency of its
coarse grid once, over the last ~2 s of a ~4 s run. Here every frequency of a dense grid runs
long (DENSE_DURATION_S) and every whole window after the settle is judged on its own: the
amplitude error and phase of T against T_ref in that window, by sine fits at the frequency
(elsd.experiments.sine_response over windows of whole periods nearest WINDOW_S). A frequency
passes when its run does not trip and every window meets dual-ten; the dense-rule bandwidth is
the highest grid frequency below which (and at which) every frequency passes.

The default grid is linear, DENSE_STEP_HZ apart, from DENSE_FROM_HZ to DENSE_TO_HZ (the
stretch frequency): the failures issue 19 reports are 0.05 Hz wide (9.90 Hz fails, 10.00 Hz
passes), and a log grid of 40 points per decade is 0.59 Hz apart at 10 Hz, so it would step
over them. The amplitude at each frequency is the default experiment's rule: the ratings
envelope's (elsd.scenario.envelope_amplitude, docs/model.md section 6), of the plant the run is
on: a corner is a bench, and its envelope is its own (a heavier or weaker motor is rated for a
smaller sine; elsd.sim.corners.moved). The controller keeps the nominal model either way.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from elsd.experiments import (
    BANDWIDTH_HZ, DUAL_TEN_AMPLITUDE, DUAL_TEN_PHASE_DEG, Controllers, configured, display,
    frequency_point, sine_response, tripped, _written,
)
from elsd.experiments.output import markdown_table, write_csv
from elsd.scenario import RATED_C, RATED_RAMP_S, envelope_amplitude, rated_sine
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import ARMATURE_VOLTAGE, PlantParams

DENSE_FROM_HZ, DENSE_TO_HZ, DENSE_STEP_HZ = 0.5, 15.0, 0.05
DENSE_DURATION_S = 20.0     # each run, fade-in included
DENSE_SETTLE_S = 1.5        # after the fade-in, before the first judged window
WINDOW_S = 1.0              # each judged window: the whole periods nearest this
MIN_DURATION_S = RATED_RAMP_S + DENSE_SETTLE_S + WINDOW_S
FREQUENCY_RANGE_HZ = (0.1, 50.0)
MAX_POINTS = 2000


def dense_grid(f_from: float = DENSE_FROM_HZ, f_to: float = DENSE_TO_HZ, step: float = DENSE_STEP_HZ) -> list[float]:
    """f_from, f_from + step, ... up to f_to (inclusive within a millionth of a step), rounded
    to 1e-9 Hz so that 9.9 is 9.9."""
    n = int(math.floor((f_to - f_from) / step + 1e-6))
    return [round(f_from + k * step, 9) for k in range(n + 1)]


def window_slices(n: int, dt: float, f_hz: float, start_s: float, window_s: float = WINDOW_S) -> list[slice]:
    """Consecutive windows of an n-sample record from start_s to its end, each the whole number
    of periods of f_hz nearest window_s (at least one); a partial last window is left out."""
    periods = max(1, int(round(window_s * f_hz)))
    m = int(round(periods / f_hz / dt))
    first = int(math.ceil(start_s / dt - 1e-9))
    return [slice(k, k + m) for k in range(first, n - m + 1, m)]


def judge_windows(t: np.ndarray, torque: np.ndarray, t_ref: np.ndarray, dt: float, f_hz: float,
                  start_s: float, window_s: float = WINDOW_S) -> list[dict]:
    """Every window's amplitude ratio, amplitude error, phase of T against T_ref and dual-ten
    verdict (sine_response over the window's samples), with its start time."""
    out = []
    for w in window_slices(t.size, dt, f_hz, start_s, window_s):
        span = (w.stop - w.start) * dt
        out.append({"start_s": float(t[w.start]),
                    **sine_response(t[w], torque[w], t_ref[w], dt, f_hz, span)})
    return out


def severity(window: dict) -> float:
    """How far a window is from the dual-ten band's edge: > 1 fails (the larger of the amplitude
    and phase errors, each over its limit)."""
    return max(abs(window["amplitude_ratio"] - 1.0) / DUAL_TEN_AMPLITUDE, abs(window["phase_deg"]) / DUAL_TEN_PHASE_DEG)


def frequency_verdict(f_hz: float, amplitude_rad: float, windows: list[dict], trip: dict | None) -> dict:
    """One frequency's summary: passes (no trip, at least one window, every window dual-ten), the
    first failing window, the worst window, and the spread of amplitude ratio and phase."""
    entry = {"f_hz": f_hz, "amplitude_rad": amplitude_rad, "windows": len(windows)}
    if trip is not None:
        entry.update(trip)
    failing = [w for w in windows if not w["dual_ten"]]
    entry["failing_windows"] = len(failing)
    entry["passes"] = trip is None and bool(windows) and not failing
    if windows:
        ratio = [w["amplitude_ratio"] for w in windows]
        phase = [w["phase_deg"] for w in windows]
        entry.update({"amplitude_ratio_min": min(ratio), "amplitude_ratio_max": max(ratio),
                      "amplitude_ratio_median": float(np.median(ratio)),
                      "phase_deg_min": min(phase), "phase_deg_max": max(phase),
                      "phase_deg_median": float(np.median(phase)),
                      "worst_window": max(windows, key=severity),
                      "first_failing_window": failing[0] if failing else None})
    return entry


def dense_rule_bandwidth(points: list[dict]) -> tuple[float, dict | None]:
    """(the highest frequency up to which every point passes, 0 if the first fails; the first
    failing point or None). points in ascending frequency, each with "f_hz" and "passes"."""
    bandwidth = 0.0
    for p in points:
        if not p["passes"]:
            return bandwidth, p
        bandwidth = float(p["f_hz"])
    return bandwidth, None


def amplitude_at(params: PlantParams, f_hz: float) -> float:
    """The default bandwidth experiment's amplitude rule: the ratings envelope's of the plant
    `params` (the bench the run is on)."""
    return envelope_amplitude(params, f_hz)


def dense_point(setup: SimSetup, controller: str, gains, f_hz: float, amplitude_rad: float,
                settle_s: float = DENSE_SETTLE_S) -> tuple[dict, list[dict]]:
    """(frequency verdict, its windows) of one run of setup (a rated sine at f_hz)."""
    run = simulate_fast(setup, controller, gains)
    trip = tripped(run)
    windows = judge_windows(run.t, run.torque, run.t_ref, setup.dt, f_hz, RATED_RAMP_S + settle_s)
    return frequency_verdict(f_hz, amplitude_rad, windows, trip), windows


def _failure_text(p: dict) -> str:
    if "tripped" in p:
        return f"{p['f_hz']:g} Hz tripped: {p['tripped']} at {p['trip_time_s']:.3f} s"
    w = p.get("first_failing_window")
    if w is None:
        return f"{p['f_hz']:g} Hz: no whole window"
    return (f"{p['f_hz']:g} Hz, window at {w['start_s']:.2f} s: amplitude {w['amplitude_error_pct']:+.1f} %, "
            f"phase {w['phase_deg']:+.1f} deg")


def dense_bandwidth(params: PlantParams, controllers: Controllers, out: Path, dt: float = 1e-3,
                    frequencies=None, duration_s: float = DENSE_DURATION_S, settle_s: float = DENSE_SETTLE_S,
                    plants: dict[str, PlantParams] | None = None, command: str = ARMATURE_VOLTAGE) -> dict:
    """The dense verification of every controller on every plant (default: nominal only; the
    controller keeps the nominal model), each plant at its own envelope, protections on; writes results.json, results.md,
    dense_points.csv, dense_windows.csv and dense_bode.png in out; returns the results."""
    freqs = dense_grid() if frequencies is None else [float(f) for f in frequencies]
    plants = {"nominal": params} if plants is None else plants
    started = time.perf_counter()
    results: dict = {"frequencies_hz": freqs, "duration_s": duration_s, "settle_s": settle_s,
                     "window_s": WINDOW_S, "rule": "every frequency up to the bandwidth passes dual-ten "
                     "in every window after the fade-in and the settle; a trip fails", "controllers": {}}
    point_cols: dict[str, list] = {k: [] for k in (
        "controller", "plant", "f_hz", "amplitude_rad", "passes", "tripped", "windows", "failing_windows",
        "amplitude_ratio_min", "amplitude_ratio_median", "amplitude_ratio_max",
        "phase_deg_min", "phase_deg_median", "phase_deg_max", "worst_amplitude_error_pct", "worst_phase_deg")}
    window_cols: dict[str, list] = {k: [] for k in (
        "controller", "plant", "f_hz", "start_s", "amplitude_error_pct", "phase_deg", "dual_ten")}
    names = {label: i for i, label in enumerate(controllers)}
    plant_ids = {name: i for i, name in enumerate(plants)}
    rows, fail_lines = [], []
    for label, item in controllers.items():
        entry = {"plants": {}}
        for plant_name, plant in plants.items():
            points = []
            for f in freqs:
                a = amplitude_at(plant, f)
                setup = SimSetup(rated_sine(f, a, duration_s), params, dt, command=command).on(plant)
                setup, kind, gains = configured(setup, item)
                point, windows = dense_point(setup, kind, gains, f, a, settle_s)
                points.append(point)
                worst = point.get("worst_window") or {}
                for key, value in (("controller", names[label]), ("plant", plant_ids[plant_name]), ("f_hz", f),
                                   ("amplitude_rad", a), ("passes", point["passes"]),
                                   ("tripped", "tripped" in point), ("windows", point["windows"]),
                                   ("failing_windows", point["failing_windows"]),
                                   ("worst_amplitude_error_pct", worst.get("amplitude_error_pct", np.nan)),
                                   ("worst_phase_deg", worst.get("phase_deg", np.nan))):
                    point_cols[key].append(value)
                for key in ("amplitude_ratio_min", "amplitude_ratio_median", "amplitude_ratio_max",
                            "phase_deg_min", "phase_deg_median", "phase_deg_max"):
                    point_cols[key].append(point.get(key, np.nan))
                for w in windows:
                    for key, value in (("controller", names[label]), ("plant", plant_ids[plant_name]), ("f_hz", f),
                                       ("start_s", w["start_s"]), ("amplitude_error_pct", w["amplitude_error_pct"]),
                                       ("phase_deg", w["phase_deg"]), ("dual_ten", w["dual_ten"])):
                        window_cols[key].append(value)
            bw, first = dense_rule_bandwidth(points)
            failing = [p for p in points if not p["passes"]]
            entry["plants"][plant_name] = {"bandwidth_hz": bw, "first_failure": first,
                                           "failing_frequencies_hz": [p["f_hz"] for p in failing],
                                           "points": points}
            rows.append([display(label), plant_name,
                         f"{bw:g} Hz" + (" (the whole grid)" if first is None else ""),
                         "-" if first is None else _failure_text(first), f"{len(failing)} of {len(points)}"])
            if failing:
                shown = ", ".join(f"{p['f_hz']:g}" for p in failing[:60]) + (" ..." if len(failing) > 60 else "")
                fail_lines.append(f"- {display(label)}, {plant_name}: {shown}")
        results["controllers"][label] = entry
    results["old_grid"] = _old_grid(params, controllers, freqs, dt, command)
    results["wall_time_s"] = time.perf_counter() - started
    write_csv(out / "dense_points.csv", point_cols)
    write_csv(out / "dense_windows.csv", window_cols)
    _dense_bode(out / "dense_bode.png", results)
    key = ", ".join(f"{i} = {display(k)}" for k, i in names.items())
    pkey = ", ".join(f"{i} = {k}" for k, i in plant_ids.items())
    grid = (f"{len(freqs)} frequencies, {freqs[0]:g} to {freqs[-1]:g} Hz"
            + (f", {freqs[1] - freqs[0]:.3g} Hz apart" if len(freqs) > 1 else ""))
    text = (f"# Dense dual-ten verification (rated set, gradient loading C = {RATED_C:g} N.m/rad)\n\n"
            f"{grid}; each run {duration_s:g} s (fade-in {RATED_RAMP_S:g} s, settle {settle_s:g} s), then "
            f"every window of the whole periods nearest {WINDOW_S:g} s judged: |amplitude error| <= "
            f"{100 * DUAL_TEN_AMPLITUDE:g} % and |phase| <= {DUAL_TEN_PHASE_DEG:g} deg of T against T_ref "
            f"(sine fits at the frequency). Dense-rule bandwidth: the highest frequency up to which every "
            f"frequency passes in every window (a trip fails). Each plant runs at its own ratings "
            f"envelope (amplitude_rad in the CSV); the controller keeps the nominal model.\n\n"
            + markdown_table(["controller", "plant", "dense-rule bandwidth", "first failure", "failing frequencies"],
                             rows)
            + ("\nFailing frequencies [Hz]:\n\n" + "\n".join(fail_lines) + "\n" if fail_lines else "")
            + _worst_tables(results, next(iter(plants)))
            + f"\nCSV: dense_points.csv (per frequency; worst window), dense_windows.csv (every window); "
            f"controller column {key}; plant column {pkey}.\n\nWall time {results['wall_time_s']:.1f} s.\n")
    return _written(out, text, results)


def _worst_tables(results: dict, plant: str) -> str:
    """Per controller, the worst window of every frequency on `plant` (the CSVs have every plant)."""
    text = ""
    for label, entry in results["controllers"].items():
        rows = []
        for p in entry["plants"][plant]["points"]:
            w = p.get("worst_window")
            rows.append([f"{p['f_hz']:g}", f"{p['windows']}", f"{p['failing_windows']}",
                         "yes" if p["passes"] else "no"]
                        + ([f"{w['start_s']:.2f}", f"{w['amplitude_error_pct']:+.2f} %", f"{w['phase_deg']:+.2f}"]
                           if w else ["-", "-", "-"])
                        + [f"{p['tripped']} at {p['trip_time_s']:.3f} s" if "tripped" in p else ""])
        text += (f"\n{display(label)}, {plant}: the worst window of each frequency\n\n"
                 + markdown_table(["f [Hz]", "windows", "failing", "passes", "worst window at [s]",
                                   "amplitude error", "phase [deg]", "trip"], rows))
    return text


def _old_grid(params: PlantParams, controllers: Controllers, freqs: list[float], dt: float, command: str) -> dict:
    """The default experiment's own verdict (its ~4 s run) at its grid's frequencies inside the
    dense range, nominal plant: the points the plot marks."""
    inside = [f for f in BANDWIDTH_HZ if freqs[0] - 1e-9 <= f <= freqs[-1] + 1e-9]
    out = {}
    for label, item in controllers.items():
        points = []
        for f in inside:
            a = amplitude_at(params, f)
            setup = SimSetup(rated_sine(f, a, RATED_RAMP_S + 1.5 + max(2.0, 1.0 / f)), params, dt, command=command)
            points.append({"f_hz": f, **frequency_point(*configured(setup, item), f, 2.0)})
        out[label] = points
    return out


def _dense_bode(path: Path, results: dict) -> None:
    """Per controller (columns): amplitude ratio and phase against frequency, the median of the
    windows drawn and their spread (min to max) shaded, per plant (the nominal black, each single
    corner its colour, the joint corners one grey); the dual-ten band green; the nominal plant's
    failing frequencies red ticks, every plant's tripped runs crosses; the default experiment's
    grid points marked; one legend under the panels."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    labels = list(results["controllers"])
    plants = list(results["controllers"][labels[0]]["plants"])
    joint = [n for n in plants if n.startswith("joint ")]
    single = [n for n in plants if n != "nominal" and n not in joint]
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours = {"nominal": "k", **{n: cycle[i % len(cycle)] for i, n in enumerate(single)},
               **{n: "0.55" for n in joint}}
    handles = [Line2D([], [], color=colours[n], linewidth=1.4 if n == "nominal" else 0.8, label=n)
               for n in plants if n not in joint]
    if joint:
        handles.append(Line2D([], [], color="0.55", linewidth=0.6, label=f"the {len(joint)} joint corners"))
    rows_of_legend = math.ceil((len(handles) + 2) / 4)
    height = 6.4 + 0.22 * rows_of_legend
    fig, axes = plt.subplots(2, len(labels), figsize=(4.6 * len(labels), height), dpi=110, sharex=True,
                             squeeze=False)
    for col, label in enumerate(labels):
        amp_ax, ph_ax = axes[0, col], axes[1, col]
        for name, data in results["controllers"][label]["plants"].items():
            ok = [p for p in data["points"] if p["windows"]]
            f = np.array([p["f_hz"] for p in ok])
            colour = colours[name]
            width = 1.4 if name == "nominal" else 0.5 if name in joint else 0.7
            for ax, key in ((amp_ax, "amplitude_ratio"), (ph_ax, "phase_deg")):
                if not ok:
                    continue
                ax.plot(f, [p[f"{key}_median"] for p in ok], color=colour, linewidth=width,
                        zorder=3 if name == "nominal" else 2)
                ax.fill_between(f, [p[f"{key}_min"] for p in ok], [p[f"{key}_max"] for p in ok],
                                color=colour, alpha=0.25 if name == "nominal" else 0.05 if name in joint else 0.1,
                                linewidth=0)
            # a run that tripped, on any plant: its windows before the trip may look fine
            trips = [p["f_hz"] for p in data["points"] if "tripped" in p]
            if trips:
                amp_ax.plot(trips, [0.55] * len(trips), "x", markersize=4, color=colour)
            if name == "nominal":
                for p in data["points"]:
                    if not p["passes"]:
                        amp_ax.axvline(p["f_hz"], color="r", alpha=0.25, linewidth=0.8)
        old = [p for p in results["old_grid"].get(label, []) if "tripped" not in p]
        if old:
            amp_ax.plot([p["f_hz"] for p in old], [p["amplitude_ratio"] for p in old], "o", mfc="none",
                        color="tab:blue", zorder=4)
            ph_ax.plot([p["f_hz"] for p in old], [p["phase_deg"] for p in old], "o", mfc="none", color="tab:blue",
                       zorder=4)
        if not any(p["windows"] for d in results["controllers"][label]["plants"].values() for p in d["points"]):
            amp_ax.text(0.5, 0.75, "every run tripped before its first window", transform=amp_ax.transAxes,
                        ha="center", fontsize=8)
        amp_ax.axhspan(1.0 - DUAL_TEN_AMPLITUDE, 1.0 + DUAL_TEN_AMPLITUDE, color="g", alpha=0.12)
        ph_ax.axhspan(-DUAL_TEN_PHASE_DEG, DUAL_TEN_PHASE_DEG, color="g", alpha=0.12)
        amp_ax.set_ylim(0.5, 1.5)
        ph_ax.set_ylim(-45, 45)
        for ax in (amp_ax, ph_ax):
            ax.grid(True, alpha=0.3)
        amp_ax.set_title(display(label))
        amp_ax.set_ylabel("|T| / |T_ref| per window")
        ph_ax.set_ylabel("phase of T vs T_ref [deg]")
        ph_ax.set_xlabel("frequency [Hz]")
    handles += [Line2D([], [], marker="x", linestyle="none", color="0.3", label="x at 0.55: a run that tripped"),
                Line2D([], [], marker="o", mfc="none", linestyle="none", color="tab:blue",
                       label="the default grid (4 s run)")]
    legend_h = 0.22 * rows_of_legend / height + 0.02
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.suptitle("Dense response: line the median of the 1 s windows, shaded their spread; green the dual-ten band;\n"
                 "red: the frequency fails on the nominal plant (a window or a trip)", fontsize=8)
    fig.tight_layout(rect=(0.0, legend_h, 1.0, 0.96))
    fig.savefig(path)
    plt.close(fig)

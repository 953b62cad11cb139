"""The thesis' experiments (chapter 5) on our model: extra-torque, compare, step, random.

Each takes the plant parameters, the controllers to compare as {label: (controller, gains)},
the scenario set ("rated" or "thesis") and an output folder, and writes results.json, a
Markdown table (results.md), CSV time series and PNG plots there. Pure of any CLI concern.
`command` is what the loading drive takes (SimSetup.command; the controllers' gains must be
tuned for it): the armature voltage of the DBC drive by default, or a CiA 402 drive's motor
torque.
The runs apply the bench's protections (elsd/sim/engine.py): a run that trips is reported as
tripped (which protection, when) instead of its metrics; its series end there (NaN after).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from elsd.experiments.output import markdown_table, plot, write_csv, write_json
from elsd.reference import Step
from elsd.metrics import iae, max_abs, sine_fit, step_info, whole_periods
from elsd.sim.corners import corners
from elsd.sim.engine import Run, SimSetup, simulate_fast
from elsd.sim.margin import min_margin, rated_setups
from elsd.scenario import (
    ENVELOPE_HEADROOM, RATED_AMPLITUDE_RAD, RATED_C, RATED_RAMP_S, binding_constraint, envelope_amplitude,
    full_amplitude_limit_hz, get_scenario, on_bench, rated_sine,
)
from elsd.schema import ConfigError
from plant_emulator.params import ARMATURE_VOLTAGE, DRIVE_GAIN_FIELD, MOTOR_TORQUE, PlantParams

FREQUENCIES = (1, 5, 10)
LABELS = {"stsmc_gwo": "GWO-STSMC", "pid_gwo": "GWO-PID", "pid_zn": "ZN-PID"}
COMMAND_UNITS = {ARMATURE_VOLTAGE: "v", MOTOR_TORQUE: "nm"}      # of the CSVs' command columns


def display(key: str) -> str:
    """A controller's label in tables: "pid_gwo+motion" -> "GWO-PID+motion"."""
    name, plus, variant = key.partition("+")
    return LABELS.get(name, name) + plus + variant
# {label: (controller, gains)} or (controller, gains, ControlOptions): the options carry the
# controller's switches (compensation: none | motion, the observer), as a gain file does.
Controllers = dict[str, tuple]


def configured(setup: SimSetup, entry: tuple) -> tuple[SimSetup, str, dict]:
    """(setup with the entry's controller options, controller, gains)."""
    kind, gains, *options = entry
    return (replace(setup, options=options[0]) if options else setup), kind, gains


def compensation_both_ways(controllers: Controllers) -> Controllers:
    """Each controller with its own switches, and also with motion compensation switched the
    other way (the compensation off/on comparison): {"pid_gwo": ..., "pid_gwo+none": ...}."""
    from elsd.control import ControlOptions

    out: Controllers = {}
    for name, (kind, gains, *options) in controllers.items():
        own = options[0] if options else ControlOptions()
        other = "none" if own.compensation != "none" else "motion"
        out[name] = (kind, gains, own)
        out[f"{name}+{other}"] = (kind, gains, replace(own, compensation=other))
    return out


def shipped_controllers(command: str = ARMATURE_VOLTAGE) -> Controllers:
    """The shipped gain files for a drive taking `command`, with their own switches, each also
    with compensation switched."""
    from elsd.gains import DEFAULT_GAIN_FILES, default_gain_path, load_gain_file

    files = {name: load_gain_file(default_gain_path(name, command=command), expect_command=command)
             for name in DEFAULT_GAIN_FILES}
    return compensation_both_ways({name: (gf.controller, gf.gains, gf.options) for name, gf in files.items()})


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


def closed_extra_scenario(base, scenario_set: str):
    """The open-loop extra-torque scenario `base` with the loading loop on and T_ref = 0 (limits
    and protections as the set has them)."""
    return base.with_(loading_enabled=True, torque=Step(0.0), limits=scenario_set == "rated",
                      name=base.name.replace("-extra-", "-extra-closed-"),
                      description=base.description.replace("open loop, U_d = 0", "closed loop"))


def extra_torque(params: PlantParams, scenario_set: str, out: Path, dt: float = 1e-3,
                 controllers: Controllers | None = None,
                 plants: dict[str, PlantParams] | None = None, command: str = ARMATURE_VOLTAGE) -> dict:
    """Open loop, U_d = 0, T_ref = 0: the torque the moving actuator, friction and the unknown
    disturbance put on the shaft. Components are exact differences of runs (they sum to the
    total at every instant): motion = friction off and disturbance off; friction = (friction on)
    - motion; disturbance = (all on) - (friction on, disturbance off).

    Closed loop, T_ref = 0, the same actuator motion and disturbance, each controller on
    (default: the shipped gain files, compensation off and on), on the nominal plant and every
    corner (controller model nominal; on the rated set each corner's motion at its own envelope,
    elsd.scenario.on_bench), limits and protections as the set has them:
    suppression = 1 - peak |T_closed| / peak |T_open| of the same plant's open-loop total."""
    controllers = shipped_controllers(command) if controllers is None else controllers
    plants = corners(params, command=command) if plants is None else plants
    results, rows, closed_rows = {}, [], []
    for f in FREQUENCIES:
        base = get_scenario(f"{scenario_set}-extra-{f}hz")

        def torque(plant=params, **changes):
            return simulate_fast(SimSetup(base.with_(**changes), params, dt, command=command).on(plant), None).torque
        motion = torque(friction=False, disturbance=False)
        with_friction = torque(friction=True, disturbance=False)
        total = torque(friction=True, disturbance=True)
        t = np.arange(total.size) * dt
        parts = {"motion": motion, "friction": with_friction - motion,
                 "disturbance": total - with_friction, "total": total}
        peaks = {k: max_abs(v) for k, v in parts.items()}
        results[str(f)] = {f"{k}_peak_nm": v for k, v in peaks.items()}
        rows.append([f"{f} Hz", peaks["motion"], peaks["friction"], peaks["disturbance"], peaks["total"]])
        closed = closed_extra_scenario(base, scenario_set)
        closed_series = {}
        results[str(f)]["closed_loop"] = {}
        # each corner at its own envelope (on_bench: the bench it is), open and closed loop alike
        open_peaks = {name: peaks["total"] if plant is params else max_abs(simulate_fast(SimSetup(
                          on_bench(base, plant, params), params, dt, command=command).on(plant), None).torque)
                      for name, plant in plants.items()}
        for label, item in controllers.items():
            per_plant = {}
            for plant_name, plant in plants.items():
                open_peak = open_peaks[plant_name]
                run = simulate_fast(*configured(SimSetup(on_bench(closed, plant, params), params, dt,
                                                         command=command).on(plant), item))
                if plant is params:
                    closed_series[label] = run
                per_plant[plant_name] = tripped(run) or {
                    "peak_nm": max_abs(run.torque), "open_loop_peak_nm": open_peak,
                    "suppression": 1.0 - max_abs(run.torque) / open_peak}
                e = per_plant[plant_name]
                closed_rows.append([f"{f} Hz", display(label), plant_name]
                                   + ([tripped_text(e), "-", "-"] if "tripped" in e else
                                      [e["open_loop_peak_nm"], e["peak_nm"], f"{100 * e['suppression']:.2f} %"]))
            results[str(f)]["closed_loop"][label] = per_plant
        n = t.size
        write_csv(out / f"extra_torque_{f}hz.csv", {"t_s": t, **{f"{k}_nm": v for k, v in parts.items()}})
        write_csv(out / f"extra_torque_closed_{f}hz.csv",
                  {"t_s": t, **{f"torque_{k}_nm": padded(r.torque, n) for k, r in closed_series.items()}})
        plot(out / f"extra_torque_{f}hz.png", t, parts, f"Extra torque, {base.description}",
             "shaft torque [N.m]", t_max=3.0)
        plot(out / f"extra_torque_closed_{f}hz.png", t,
             {"open loop": total, **{display(k): padded(r.torque, n) for k, r in closed_series.items()}},
             f"Extra torque, {closed.description}", "shaft torque [N.m]", t_max=3.0)
    table = markdown_table(["frequency", "actuator motion [N.m]", "friction [N.m]",
                            "unknown disturbance [N.m]", "total [N.m]"], rows)
    closed_table = markdown_table(["frequency", "controller", "plant", "open-loop peak [N.m]",
                                   "closed-loop peak [N.m]", "suppression"], closed_rows)
    return _written(out, (
        f"# Extra torque ({scenario_set} set), peak |T|\n\nOpen loop (U_d = 0):\n\n{table}\n"
        f"Closed loop, T_ref = 0 (suppression = 1 - peak |T_closed| / peak |T_open| of the same "
        f"plant; label+motion / +none: the gain file with compensation switched):\n\n{closed_table}"), results)


def _written(out: Path, text: str, results: dict) -> dict:
    """An experiment's report: results.md (text) and results.json (results) in out; results."""
    (out / "results.md").write_text(text)
    write_json(out / "results.json", results)
    return results


def _runs(setup: SimSetup, controllers: Controllers) -> tuple[np.ndarray, np.ndarray, dict]:
    """The scenario's signals, their time axis and every controller's run on them, by label."""
    sig = setup.signals()
    t = np.arange(sig.shape[1]) * setup.dt
    return sig, t, {label: simulate_fast(*configured(setup, item), sig=sig) for label, item in controllers.items()}


def _traces(series: dict, t: np.ndarray, signal: str, name: str | None = None) -> dict:
    """One run signal (torque, error, command) of every controller over the time axis t (a run
    that tripped padded), keyed by name.format(label), or by the label's display name."""
    return {(name.format(k) if name else display(k)): padded(getattr(r, signal), t.size) for k, r in series.items()}


def compare(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
            dt: float = 1e-3, command: str = ARMATURE_VOLTAGE) -> dict:
    """Tables 5.5-5.8: IAE over 10 s and max |e| per controller and frequency, and the
    suppression rate of GWO-STSMC against each PID, 1 - IAE_stsmc / IAE_pid."""
    results: dict = {}
    rows = []
    for f in FREQUENCIES:
        setup = SimSetup(get_scenario(f"{scenario_set}-sine-{f}hz"), params, dt, command=command)
        sig, t, series = _runs(setup, controllers)
        ref = sig[2]
        entry = {label: tracking(run, dt) for label, run in series.items()}
        results[str(f)] = entry
        write_csv(out / f"compare_{f}hz.csv", {"t_s": t, "torque_ref_nm": ref,
                  **_traces(series, t, "torque", "torque_{}_nm"), **_traces(series, t, "error", "error_{}_nm"),
                  **_traces(series, t, "command", "command_{}_" + COMMAND_UNITS[command])})
        plot(out / f"tracking_{f}hz.png", t, {"reference": ref, **_traces(series, t, "torque")},
             f"Loading torque tracking, {setup.scenario.description}", "torque [N.m]", t_max=2.0)
        plot(out / f"error_{f}hz.png", t, _traces(series, t, "error"),
             f"Tracking error, {f} Hz", "error [N.m]", t_max=2.0)
        for label in controllers:
            e = entry[label]
            rows.append([f"{f} Hz", display(label)]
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
    return _written(out, text, results)


def step(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
         dt: float = 1e-3, command: str = ARMATURE_VOLTAGE) -> dict:
    """Table 5.9: 100 N.m step, actuator held; rise time, settling time (2 %), overshoot."""
    setup = SimSetup(get_scenario(f"{scenario_set}-step"), params, dt, command=command)
    results, rows = {}, []
    _, t, series = _runs(setup, controllers)
    for label, run in series.items():
        info = tripped(run)
        if info is None:
            info = step_info(run.t, run.torque, 100.0)
            info["iae"] = iae(run.error, dt)
            rows.append([display(label), info["rise_time_s"], info["settling_time_s"],
                         info["overshoot_pct"]])
        else:
            rows.append([display(label), tripped_text(info), "-", "-"])
        results[label] = info
    write_csv(out / "step.csv", {"t_s": t, **_traces(series, t, "torque", "torque_{}_nm")})
    plot(out / "step.png", t, {"reference": np.full_like(t, 100.0), **_traces(series, t, "torque")},
         f"Step response, {setup.scenario.description}", "torque [N.m]")
    plot(out / "step_error.png", t, _traces(series, t, "error"),
         "Step response tracking error", "error [N.m]")
    return _written(out, f"# Step response ({scenario_set} set)\n\n" + markdown_table(
        ["controller", "rise time [s]", "settling time [s]", "overshoot [%]"], rows), results)


def random(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
           dt: float = 1e-3, command: str = ARMATURE_VOLTAGE) -> dict:
    """Fig. 5.17: band-limited random reference tracking."""
    setup = SimSetup(get_scenario(f"{scenario_set}-random"), params, dt, command=command)
    results, rows = {}, []
    sig, t, series = _runs(setup, controllers)
    for label, run in series.items():
        e = results[label] = tracking(run, dt)
        rows.append([display(label)]
                    + ([tripped_text(e), "-"] if "tripped" in e else [e["iae"], e["max_abs_error"]]))
    write_csv(out / "random.csv", {"t_s": t, "torque_ref_nm": sig[2], **_traces(series, t, "torque", "torque_{}_nm")})
    plot(out / "random.png", t, {"reference": sig[2], **_traces(series, t, "torque")},
         f"Random reference tracking, {setup.scenario.description}", "torque [N.m]")
    return _written(out, f"# Random reference ({scenario_set} set)\n\n" + markdown_table(
        ["controller", "IAE [N.m.s]", "max |e| [N.m]"], rows), results)


BANDWIDTH_HZ = (0.5, 1, 2, 3, 5, 7, 10, 12, 15, 20, 25, 30)
DUAL_TEN_AMPLITUDE, DUAL_TEN_PHASE_DEG = 0.10, 10.0
# the amplitude keeps the motor and the actuator 10 % below each rating when tracking (the
# envelope's headroom, elsd.scenario.envelope_amplitude; the name from when speed was the only one)
SPEED_HEADROOM = ENVELOPE_HEADROOM
MARGIN_SCENARIO = "rated-sine-1hz"


def frequency_point(setup: SimSetup, controller: str, gains, f_hz: float, measure_s: float) -> dict:
    """Amplitude ratio and phase of T against T_ref at f_hz, sine fits over the run's last
    whole periods (about measure_s), or the run's trip."""
    run = simulate_fast(setup, controller, gains)
    out = tripped(run)
    if out is not None:
        return out
    return {**sine_response(run.t, run.torque, run.t_ref, setup.dt, f_hz, measure_s),
            "max_motor_speed_rad_s": float(np.max(np.abs(run.trace[4])))}


def sine_response(t: np.ndarray, torque: np.ndarray, t_ref: np.ndarray, dt: float, f_hz: float,
                  measure_s: float) -> dict:
    """Amplitude ratio, phase of T against T_ref at f_hz and the dual-ten verdict, from sine fits
    over the record's last whole periods (about measure_s)."""
    window = whole_periods(t.size, dt, f_hz, measure_s)
    amp_t, ph_t = sine_fit(t[window], torque[window], f_hz)
    amp_r, ph_r = sine_fit(t[window], t_ref[window], f_hz)
    phase = float(np.degrees(np.angle(np.exp(1j * (ph_t - ph_r)))))
    ratio = amp_t / amp_r
    return {"amplitude_ratio": ratio, "amplitude_error_pct": 100.0 * (ratio - 1.0), "phase_deg": phase,
            "dual_ten": bool(abs(ratio - 1.0) <= DUAL_TEN_AMPLITUDE and abs(phase) <= DUAL_TEN_PHASE_DEG)}


def dual_ten_bandwidth(freqs, points) -> float:
    """The highest frequency up to which every point meets the dual-ten (0 if the first fails)."""
    bandwidth = 0.0
    for f, point in zip(freqs, points):
        if not point.get("dual_ten", False):
            break
        bandwidth = float(f)
    return bandwidth


def bandwidth(params: PlantParams, controllers: Controllers, scenario_set: str, out: Path,
              dt: float = 1e-3, frequencies=BANDWIDTH_HZ, settle_s: float = 1.5,
              measure_s: float = 2.0, plants: dict[str, PlantParams] | None = None,
              command: str = ARMATURE_VOLTAGE) -> dict:
    """Closed-loop loading frequency response with the actuator moving: stepped sines under
    gradient loading T_ref = C theta_ref (C = 200 N.m/rad), each controller on the nominal plant
    and every corner (the controller keeps the nominal model), protections on. The amplitude
    is the ratings envelope's at each frequency (envelope_amplitude of params: 0.5 rad, reduced
    where the motor's speed, RMS or peak torque or the actuator's voltage forbids it, with
    SPEED_HEADROOM), a corner's its own (the bench it is: elsd.sim.corners.moved). Per
    frequency: amplitude ratio and phase of T against T_ref by sine fits over whole periods
    after the fade-in and settle_s; the dual-ten bandwidth; the gain margin
    on K1 of each controller, nominal: the minimum over every rated scenario, each >= 10 s
    (elsd.sim.margin.min_margin; MARGIN_SCENARIO is bisected first)."""
    check_set("bandwidth", scenario_set)
    plants = corners(params, command=command) if plants is None else plants
    freqs = list(frequencies)
    # the envelope (docs/model.md section 6): the full amplitude up to full_hz, then the binding rating's
    full_hz = full_amplitude_limit_hz(params)
    amplitudes = [envelope_amplitude(params, f) for f in freqs]
    binding = [binding_constraint(params, f) for f in freqs]
    duration = {f: RATED_RAMP_S + settle_s + max(measure_s, 1.0 / f) for f in freqs}
    results: dict = {"frequencies_hz": freqs, "amplitudes_rad": amplitudes,
                     "amplitude_binding": binding, "full_amplitude_limit_hz": full_hz,
                     "amplitude_reduced_from_hz": full_hz, "envelope_headroom": SPEED_HEADROOM,
                     "controllers": {}}
    bw_rows, point_rows = [], []
    # the K1 margin's minimum over every rated scenario, each run >= 10 s (issue 19)
    margin_base = SimSetup(get_scenario(MARGIN_SCENARIO), params, dt, command=command)
    for label, item in controllers.items():
        setups = {name: configured(s, item)[0] for name, s in rated_setups(margin_base).items()}
        margin = min_margin(setups, *configured(margin_base, item)[1:])
        entry = {"gain_margin_k1": margin.minimum, "gain_margin_scenario": margin.scenario, "plants": {}}
        for plant_name, plant in plants.items():
            points = []
            for f, a in zip(freqs, amplitudes):
                a = a if plant is params else envelope_amplitude(plant, f)      # each bench its own envelope
                setup = SimSetup(rated_sine(f, a, duration[f]), params, dt, command=command).on(plant)
                points.append({"f_hz": f, "amplitude_rad": a,
                               **frequency_point(*configured(setup, item), f, measure_s)})
            bw = dual_ten_bandwidth(freqs, points)
            entry["plants"][plant_name] = {"bandwidth_hz": bw, "points": points}
            trips = [f"{p['f_hz']:g} Hz: {p['tripped']}" for p in points if "tripped" in p]
            bw_rows.append([display(label), plant_name, f"{bw:g} Hz",
                            ", ".join(trips) or "none"])
        nominal = entry["plants"][next(iter(plants))]["points"]
        for p in nominal:
            point_rows.append([display(label), f"{p['f_hz']:g} Hz", f"{p['amplitude_rad']:.3g}"]
                              + ([tripped_text(p), "-", "-"] if "tripped" in p else
                                 [f"{p['amplitude_error_pct']:+.2f} %", f"{-p['phase_deg']:.2f}",
                                  "yes" if p["dual_ten"] else "no"]))
        results["controllers"][label] = entry
    _bode(out / "bode.png", results, plants)
    margin_rows = [[display(k), f"{v['gain_margin_k1']:.3g}", v["gain_margin_scenario"]]
                   for k, v in results["controllers"].items()]
    text = (f"# Loading bandwidth (rated set, gradient loading C = {RATED_C:g} N.m/rad)\n\n"
            f"Dual-ten: |amplitude error| <= {100 * DUAL_TEN_AMPLITUDE:g} % and |phase lag| <= "
            f"{DUAL_TEN_PHASE_DEG:g} deg at every frequency up to the bandwidth. The actuator amplitude "
            f"is the ratings envelope's (docs/model.md section 6): {RATED_AMPLITUDE_RAD:g} rad up to "
            f"{full_hz:.2f} Hz, above it the largest that keeps the motor's speed, RMS torque (T_m_nominal) "
            f"and peak torque and the actuator's voltage within {SPEED_HEADROOM:g} x their ratings "
            f"(binding: {_binding_text(freqs, binding)}), on the nominal plant; each corner runs at its own "
            f"envelope (the bench it is: a heavier or weaker motor is rated for less).\n\n"
            + markdown_table(["controller", "plant", "dual-ten bandwidth", "tripped runs"], bw_rows)
            + f"\nGain margin on K1 (plant {DRIVE_GAIN_FIELD[command]} scaled, controller model nominal): "
            f"the minimum over every rated scenario, each run >= 10 s, and the scenario that sets it:\n\n"
            + markdown_table(["controller", "gain margin", "set by"], margin_rows)
            + "\nNominal plant, per frequency (lag > 0: T behind T_ref):\n\n"
            + markdown_table(["controller", "f", "amplitude [rad]", "amplitude error", "phase lag [deg]",
                              "dual-ten"], point_rows))
    return _written(out, text, results)


def _binding_text(freqs, binding) -> str:
    """Which constraint sets the amplitude, as runs of the grid: "cap 0.5-5 Hz, rms_torque 7-30 Hz"."""
    runs: list[list] = []
    for f, b in zip(freqs, binding):
        if runs and runs[-1][0] == b:
            runs[-1][2] = f
        else:
            runs.append([b, f, f])
    return ", ".join(f"{b} {lo:g} Hz" if lo == hi else f"{b} {lo:g}-{hi:g} Hz" for b, lo, hi in runs)


def _bode(path: Path, results: dict, plants: dict) -> None:
    """Amplitude ratio and phase per controller (columns), nominal and corners, band drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(results["controllers"])
    fig, axes = plt.subplots(2, len(labels), figsize=(4.2 * len(labels), 6.0), dpi=110,
                             sharex=True, squeeze=False)
    for col, label in enumerate(labels):
        amp_ax, ph_ax = axes[0, col], axes[1, col]
        for name, data in results["controllers"][label]["plants"].items():
            ok = [p for p in data["points"] if "tripped" not in p]
            style = dict(linewidth=2.0, color="k") if name == "nominal" else dict(linewidth=0.9)
            f = [p["f_hz"] for p in ok]
            amp_ax.plot(f, [p["amplitude_ratio"] for p in ok], marker=".", label=name, **style)
            ph_ax.plot(f, [p["phase_deg"] for p in ok], marker=".", label=name, **style)
            for p in data["points"]:
                if "tripped" in p:
                    amp_ax.axvline(p["f_hz"], color="r", alpha=0.15)
        amp_ax.axhspan(1.0 - DUAL_TEN_AMPLITUDE, 1.0 + DUAL_TEN_AMPLITUDE, color="g", alpha=0.12)
        ph_ax.axhspan(-DUAL_TEN_PHASE_DEG, DUAL_TEN_PHASE_DEG, color="g", alpha=0.12)
        for ax in (amp_ax, ph_ax):
            ax.set_xscale("log")
            ax.axvline(results["full_amplitude_limit_hz"], color="grey", linestyle="--", linewidth=0.8)
            ax.grid(True, which="both", alpha=0.3)
        amp_ax.set_title(display(label))
        amp_ax.set_ylabel("|T| / |T_ref|")
        ph_ax.set_ylabel("phase of T vs T_ref [deg]")
        ph_ax.set_xlabel("frequency [Hz]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Closed-loop loading response (green: dual-ten band; dashed: full amplitude limit; "
                 "red: a run tripped)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


RATED_ONLY = {"bandwidth": "the thesis set's 50 rad sines are beyond every rating of the bench",
              "flight": "a flight's hinge moment is the bench's own load, within its ratings"}


def check_set(name: str, scenario_set: str) -> None:
    """ConfigError if the experiment does not run on that scenario set (before any work)."""
    if scenario_set != "rated" and name in RATED_ONLY:
        raise ConfigError(f"experiment {name}: only the rated set (--set rated): {RATED_ONLY[name]}")


def flight(*args, **kwargs):
    """`elsd experiment flight` (elsd.experiments.flight: imported when run, with elsd.flight)."""
    from elsd.experiments.flight import flight as run

    return run(*args, **kwargs)


EXPERIMENTS = {"extra-torque": extra_torque, "compare": compare, "step": step, "random": random,
               "bandwidth": bandwidth, "flight": flight}

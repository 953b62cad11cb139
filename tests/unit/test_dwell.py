"""The sine-dwell profiles and the report's analysis (issue 18, item 4): the dwell's amplitudes
are the bandwidth experiment's, its steps whole cycles on a sample grid and smooth, the daemon's
block build samples it exactly, and the dwell run through the offline engine and analysed by
the report agrees with `elsd experiment bandwidth` per frequency; bad runs are one line, exit 2."""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from elsd import experiments
from elsd.cli import _load_gain_files, main
from elsd.commission.report import ReportError, analyse_sim, max_difference, measured_window, report_run
from elsd.daemon.profile import PROFILE_BYTES_PER_SAMPLE, sampled_profile
from elsd.experiments import bandwidth, configured
from elsd.scenario import (
    DWELL_GRID_S, DWELL_HZ, DWELL_SPEED_HEADROOM, ENVELOPE_HEADROOM, RATED_AMPLITUDE_RAD, SHIPPED_RATINGS,
    Ratings, SineDwell, dwell_scenario, envelope_amplitude, get_scenario,
)
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import load_params

DWELLS = ("dwell-rated", "dwell-quick")


def test_the_dwell_takes_the_bandwidth_experiments_grid_ratings_and_amplitude_rule():
    p = load_params()
    assert SHIPPED_RATINGS == Ratings.of(p)
    assert DWELL_SPEED_HEADROOM == experiments.SPEED_HEADROOM == ENVELOPE_HEADROOM
    assert DWELL_HZ == tuple(f for f in experiments.BANDWIDTH_HZ if f <= 25)
    steps = get_scenario("dwell-rated").actuator.steps
    assert [s.f_hz for s in steps] == list(DWELL_HZ)
    # the experiment's own amplitude per frequency (elsd.experiments.bandwidth): the envelope's
    expected = [envelope_amplitude(p, f) for f in DWELL_HZ]
    assert [s.amplitude_rad for s in steps] == expected
    # the RMS motor torque binds from 6.62 Hz: 7 Hz reduced, 5 Hz not
    assert steps[5].amplitude_rad < RATED_AMPLITUDE_RAD == steps[4].amplitude_rad


@pytest.mark.parametrize("name", DWELLS)
def test_dwell_steps_are_whole_cycles_on_the_grid_and_smooth(name):
    scenario = get_scenario(name)
    assert scenario.limits and scenario.loading_enabled and isinstance(scenario.actuator, SineDwell)
    steps = scenario.actuator.steps
    for s in steps:
        assert s.settle_cycles >= math.ceil(1.5 * s.f_hz - 1e-9) and s.measure_cycles == max(1, round(2.0 * s.f_hz))
        assert s.t0_s / DWELL_GRID_S == pytest.approx(round(s.t0_s / DWELL_GRID_S), abs=1e-9)
        # the step ends on a zero of its sine: 2 f (end - t0) whole
        assert (s.end_s - s.t0_s) * 2 * s.f_hz == pytest.approx(round((s.end_s - s.t0_s) * 2 * s.f_hz))
        # at every 1 ms sample of the measured window the envelope is 1: the sine at full amplitude
        w = measured_window(s, 1e-3)
        theta = scenario.actuator.sample(np.arange(w.start, w.stop) * 1e-3)[0]
        assert np.max(np.abs(theta)) == pytest.approx(s.amplitude_rad, rel=2e-3)
        assert (w.stop - w.start) * 1e-3 * s.f_hz == pytest.approx(s.measure_cycles, abs=1e-3 * s.f_hz)
    assert scenario.duration_s >= steps[-1].end_s
    # at every step boundary the angle, speed and acceleration are 0 on both sides
    for s in steps:
        for t in (s.t0_s, s.end_s):
            for side in (t - 1e-9, t + 1e-9):
                v = scenario.actuator.sample(np.array([side]))
                assert all(abs(x[0]) < 1e-3 for x in v), (s.f_hz, side, v)
    # the derivatives are those of the angle: central differences at 0.1 ms
    t = np.arange(0.0, scenario.duration_s, 1e-4)
    theta, omega, alpha = scenario.actuator.sample(t)
    h = 1e-4
    assert np.max(np.abs(np.gradient(theta, h)[1:-1] - omega[1:-1])) < 2e-3 * np.max(np.abs(omega))
    # the raised cosine's second derivative jumps by r^2/2 (r = pi / ramp) where the fade-in ends and
    # the fade-out starts, so the acceleration jumps there by A r^2/2 |sin|: the central difference
    # straddling it is off by half that (4.93 rad/s^2 on a 0.5 rad step); the rest within 2e-3 of the peak
    jumps = np.zeros(t.size, dtype=bool)
    for s in steps:
        for edge in (s.t0_s + s.ramp_s, s.measure_end_s):
            jumps |= np.abs(t - edge) < 1.5 * h
            r = np.pi / s.ramp_s
            below, above = scenario.actuator.sample(np.array([edge - 1e-9, edge + 1e-9]))[2]
            theta_edge = s.amplitude_rad * np.sin(2 * np.pi * s.f_hz * (edge - s.t0_s))
            assert abs(above - below) == pytest.approx(0.5 * r * r * abs(theta_edge), rel=1e-5, abs=1e-3)
    inside = ~jumps
    inside[[0, -1]] = False
    assert np.max(np.abs(np.gradient(omega, h) - alpha)[inside]) < 2e-3 * np.max(np.abs(alpha))


def test_the_daemon_builds_the_long_dwell_in_blocks_exactly_and_in_bounded_memory():
    scenario = get_scenario("dwell-rated")
    start = time.perf_counter()
    profile = sampled_profile("dwell-rated", scenario, 1e-3)
    took = time.perf_counter() - start
    n = scenario.samples(1e-3)
    rows = scenario.references(np.arange(n) * 1e-3)
    for got, want in zip((profile.theta_ref, profile.omega_ref, profile.t_ref, profile.dt_ref, profile.ddt_ref), rows):
        assert np.array_equal(np.frombuffer(got, dtype=np.float64), want)
    print(f"\ndwell-rated: {n} samples, {n * PROFILE_BYTES_PER_SAMPLE / 1e6:.1f} MB, built in {took:.3f} s")
    assert n * PROFILE_BYTES_PER_SAMPLE < 3e6


def _experiment_points(params, label, freqs, tmp_path):
    controllers = {label: _load_gain_files(None)[label]}
    result = bandwidth(params, controllers, "rated", tmp_path, frequencies=freqs, plants={"nominal": params})
    return result["controllers"][label]["plants"]["nominal"]


def test_the_offline_dwell_analysed_by_the_report_agrees_with_the_bandwidth_experiment(tmp_path):
    """(a) of the issue's target: the contiguous dwell (each step starting from the last one's
    end, not from rest) against the experiment's separate runs, same plant, gains, period."""
    params, label = load_params(), "stsmc_gwo"
    scenario = get_scenario("dwell-quick")
    setup, kind, gains = configured(SimSetup(scenario, params, 1e-3), _load_gain_files(None)[label])
    result = analyse_sim(simulate_fast(setup, kind, gains), scenario.actuator.steps, 1e-3)
    reference = _experiment_points(params, label, result["frequencies_hz"], tmp_path)
    diff = max_difference(result["points"], reference["points"])
    assert [r["f_hz"] for r in diff["rows"]] == [1.0, 10.0]
    assert diff["amplitude_pct"] <= 1.0 and diff["phase_deg"] <= 0.5, diff
    assert result["bandwidth_hz"] == reference["bandwidth_hz"] == 10.0
    for p in result["points"]:
        assert p["iae_nm_s"] > 0 and p["rms_error_nm"] <= p["max_abs_error_nm"]
        assert p["phase_lag_deg"] == -p["phase_deg"]


def test_a_step_the_record_does_not_reach_is_listed_unmeasured():
    params = load_params()
    scenario = get_scenario("dwell-quick")
    short = scenario.with_(duration_s=scenario.actuator.steps[1].measure_start_s)
    setup, kind, gains = configured(SimSetup(short, params, 1e-3), _load_gain_files(None)["stsmc_gwo"])
    result = analyse_sim(simulate_fast(setup, kind, gains), scenario.actuator.steps, 1e-3)
    assert [p["f_hz"] for p in result["points"]] == [1.0]
    assert [u["f_hz"] for u in result["unmeasured"]] == [10.0] and "record ends" in result["unmeasured"][0]["reason"]


def _fake_run(folder, profile, outcome="completed"):
    folder.mkdir()
    doc = {"schema": "elsd-summary/1", "period_s": 0.001, "drive": {"protocol": "dbc"},
           "fault": {"kind": "OVER_TORQUE", "reason": "torque 160 N.m"} if outcome != "completed" else None,
           "runs": [{"profile": profile, "outcome": outcome, "start_cycle": 10, "end_cycle": 20}]}
    (folder / "summary.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize("case, match", [
    ("missing", "no such run folder"),
    ("not a dwell", "profile 'rated-sine-1hz' is not a sine dwell"),
    ("faulted", "outcome is 'fault'"),
    ("no can.log", "can.log: missing"),
])
def test_bad_runs_are_one_line_and_exit_2(tmp_path, capsys, case, match):
    folder = {"missing": lambda: tmp_path / "nowhere",
              "not a dwell": lambda: _fake_run(tmp_path / "run", "rated-sine-1hz"),
              "faulted": lambda: _fake_run(tmp_path / "run", "dwell-quick", "fault"),
              "no can.log": lambda: _fake_run(tmp_path / "run", "dwell-quick")}[case]()
    with pytest.raises(ReportError, match=match):
        report_run(folder)
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("elsd report: error: ") and match.split(" ")[0] in err and err.count("\n") == 1
    assert not (folder / "report.md").exists()

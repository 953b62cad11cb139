"""elsd experiment bandwidth --dense (issue 19, item 2): the window judgement on known records,
the dense-rule bandwidth, the CLI's refusals and a small run (the full sweep runs from the CLI
only: docs/results.md section 13)."""
import json
import math

import numpy as np
import pytest

from elsd.cli import main
from elsd.experiments.dense import (
    DENSE_FROM_HZ, DENSE_TO_HZ, dense_grid, dense_rule_bandwidth, frequency_verdict, judge_windows, window_slices,
)

DT, F = 1e-3, 7.58


def record(duration_s=20.0, f=F):
    t = np.arange(int(round(duration_s / DT))) * DT
    return t, 100.0 * np.sin(2 * math.pi * f * t)


def test_windows_are_the_whole_periods_nearest_one_second_back_to_back_from_the_settle():
    t, _ = record()
    windows = window_slices(t.size, DT, F, 2.0)
    m = int(round(8 / F / DT))                       # 8 periods of 7.58 Hz: 1.055 s
    assert windows[0].start == 2000 and all(w.stop - w.start == m for w in windows)
    assert all(a.stop == b.start for a, b in zip(windows, windows[1:]))
    assert windows[-1].stop <= t.size < windows[-1].stop + m        # no partial window
    assert len(windows) == 17
    assert window_slices(t.size, DT, 0.5, 2.0)[0].stop - 2000 == 2000     # at least one period


def test_a_clean_record_passes_every_window():
    t, ref = record()
    windows = judge_windows(t, 1.03 * ref + 5.0, ref, DT, F, 2.0)
    assert len(windows) == 17 and all(w["dual_ten"] for w in windows)
    assert all(w["amplitude_error_pct"] == pytest.approx(3.0, abs=1e-6) for w in windows)
    assert frequency_verdict(F, 0.5, windows, None)["passes"]


@pytest.mark.parametrize("change", ["amplitude", "phase"])
def test_a_step_in_one_window_fails_exactly_that_window(change):
    t, ref = record()
    w = window_slices(t.size, DT, F, 2.0)[6]
    torque = ref.copy()
    if change == "amplitude":
        torque[w] *= 1.12                                              # +12 % in that window only
    else:
        torque[w] = 100.0 * np.sin(2 * math.pi * F * t[w] - math.radians(12.0))    # 12 deg behind
    windows = judge_windows(t, torque, ref, DT, F, 2.0)
    failing = [i for i, x in enumerate(windows) if not x["dual_ten"]]
    assert failing == [6]
    bad = windows[6]
    assert bad["start_s"] == pytest.approx(t[w.start])
    if change == "amplitude":
        assert bad["amplitude_error_pct"] == pytest.approx(12.0, abs=1e-6)
    else:
        assert bad["phase_deg"] == pytest.approx(-12.0, abs=1e-6)
    verdict = frequency_verdict(F, 0.5, windows, None)
    assert not verdict["passes"] and verdict["failing_windows"] == 1
    assert verdict["first_failing_window"] is bad and verdict["worst_window"] is bad


def test_a_trip_or_no_window_fails_the_frequency():
    t, ref = record()
    windows = judge_windows(t, ref, ref, DT, F, 2.0)
    assert not frequency_verdict(F, 0.5, windows, {"tripped": "overtorque", "trip_time_s": 19.0})["passes"]
    assert not frequency_verdict(F, 0.5, [], None)["passes"]


def test_the_dense_rule_bandwidth_is_the_last_frequency_before_the_first_failure():
    def points(*passes):
        return [{"f_hz": 1.0 + 0.5 * i, "passes": p} for i, p in enumerate(passes)]
    bw, first = dense_rule_bandwidth(points(True, True, False, True, True))
    assert bw == 1.5 and first["f_hz"] == 2.0                  # a later pass does not count
    assert dense_rule_bandwidth(points(False, True)) == (0.0, points(False)[0])
    assert dense_rule_bandwidth(points(True, True)) == (1.5, None)


def test_the_dense_grids():
    grid = dense_grid()
    assert grid[0] == DENSE_FROM_HZ and grid[-1] == DENSE_TO_HZ and len(grid) == 291
    assert max(np.diff(grid)) <= 0.05 + 1e-9
    sweep = dense_grid(9.5, 11.4, 0.05)                      # the sweep: 39 frequencies
    assert len(sweep) == 39 and 9.9 in sweep and 10.05 in sweep and sweep[-1] == 11.4


@pytest.mark.parametrize("argv, message", [
    (["compare", "--dense"], "--dense applies to `elsd experiment bandwidth` only"),
    (["bandwidth", "--from", "9"], "--from applies to `elsd experiment bandwidth --dense` only"),
    (["bandwidth", "--corners"], "--corners applies to `elsd experiment bandwidth --dense` only"),
    (["bandwidth", "--dense", "--from", "5", "--to", "4"], "--to 4 Hz is below --from 5 Hz"),
    (["bandwidth", "--dense", "--step", "0"], "argument --step: must be in [0.001, 50] Hz, got 0"),
    (["bandwidth", "--dense", "--duration", "2"], "argument --duration: must be in [3, 600] s, got 2"),
    (["bandwidth", "--dense", "--step", "0.001"], "makes 14501 frequencies, more than 2000"),
    (["bandwidth", "--joint", "0.2"], "--joint applies to `elsd experiment bandwidth --dense` and `extra-torque` only"),
    (["compare", "--joint", "0.2"], "--joint applies to `elsd experiment bandwidth --dense` and `extra-torque` only"),
    (["bandwidth", "--dense", "--joint", "1"], "argument --joint: must be in [0.01, 0.9]"),
    (["extra-torque", "--joint", "x"], "argument --joint: expected a joint spread such as 0.2, got 'x'"),
])
def test_the_cli_refuses_a_misused_dense_option_with_one_line(tmp_path, capsys, argv, message):
    try:
        code = main(["experiment", *argv, "--out", str(tmp_path / "o")])
    except SystemExit as exc:                                # argparse's refusal of a value
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists()                     # refused before any work


def test_a_small_dense_run_writes_its_files_and_judges_between_the_grid_points(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["experiment", "bandwidth", "--dense", "--from", "9.9", "--to", "10", "--step", "0.05",
                 "--duration", "5.1", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["frequencies_hz"] == [9.9, 9.95, 10.0] and res["duration_s"] == 5.1
    stsmc = res["controllers"]["stsmc_gwo"]["plants"]["nominal"]
    # Until issue 19 the shipped robust STSMC missed dual-ten at 9.90 Hz (+13.6 % in the window
    # from 3.01 s; kappa swung between its clamps, docs/model.md section 13) while the default
    # experiment passed at 10 Hz. Measured with the power-normalised kappa: every window passes,
    # worst -1.30 % / +0.26 deg at 9.9 Hz.
    assert stsmc["bandwidth_hz"] == 10.0 and stsmc["first_failure"] is None
    assert all(p["passes"] and abs(p["worst_window"]["amplitude_error_pct"]) < 5.0 for p in stsmc["points"])
    assert [p["windows"] for p in stsmc["points"]] == [3, 3, 3]        # 5.1 s - 2 s settle: 3 windows of 1.01 s or 1 s
    old = {p["f_hz"]: p for p in res["old_grid"]["stsmc_gwo"]}
    assert list(old) == [10] and old[10]["dual_ten"]
    # a failure: the Ziegler-Nichols PID trips at every frequency
    zn = res["controllers"]["pid_zn"]["plants"]["nominal"]
    assert all("tripped" in p and not p["passes"] for p in zn["points"])
    assert zn["bandwidth_hz"] == 0.0 and zn["first_failure"]["f_hz"] == 9.9
    rows = np.loadtxt(out / "dense_points.csv", delimiter=",", skiprows=1)
    assert rows.shape == (9, 16)
    windows = np.loadtxt(out / "dense_windows.csv", delimiter=",", skiprows=1)
    assert set(windows[:, 0]) <= {0, 1, 2} and (windows[:, 0] == 0).sum() == 9
    text = (out / "results.md").read_text()
    assert "| GWO-STSMC | nominal | 10 Hz (the whole grid) | - | 0 of 3 |" in text
    assert "| ZN-PID | nominal | 0 Hz | 9.9 Hz tripped: overtorque at" in text
    worst = stsmc["points"][0]["worst_window"]
    assert (f"| 9.9 | 3 | 0 | yes | {worst['start_s']:.2f} | {worst['amplitude_error_pct']:+.2f} % |"
            in text.split("GWO-STSMC, nominal: the worst window of each frequency")[1])
    assert (out / "dense_bode.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "stsmc_gwo nominal: dense-rule bandwidth 10 Hz, 0 of 3 frequencies fail" in printed
    assert "pid_zn nominal: dense-rule bandwidth 0 Hz, 3 of 3 frequencies fail" in printed


def test_a_weaker_motor_runs_at_its_own_envelope_and_holds_its_rating():
    # The K_d x0.7 corner is a motor with 70 % of the torque constant (elsd.sim.corners.moved).
    # At the nominal bench's 10 Hz amplitude (0.219 rad) its 20 s run asks 1/0.7 of the current
    # and tripped the I2t at 17.6 s (issue 19, the dense sweep's corners; a run beyond its
    # rating). At its own envelope it completes and passes.
    from elsd.cli import _load_gain_files
    from elsd.experiments import configured
    from elsd.experiments.dense import amplitude_at, dense_point
    from elsd.scenario import rated_sine
    from elsd.sim.corners import corners
    from elsd.sim.engine import SimSetup
    from plant_emulator.params import load_params

    p = load_params()
    weak = corners(p)["K_d x0.7"]
    a_nominal, a_weak = amplitude_at(p, 10.0), amplitude_at(weak, 10.0)
    assert a_nominal == pytest.approx(0.219, abs=5e-4) and a_weak == pytest.approx(0.153, abs=5e-4)
    item = _load_gain_files(None)["stsmc_gwo"]
    verdicts = {}
    for a in (a_nominal, a_weak):
        setup = SimSetup(rated_sine(10.0, a, 20.0), p).on(weak)
        verdicts[a] = dense_point(*configured(setup, item), 10.0, a)[0]
    assert verdicts[a_nominal]["tripped"] == "motor_overload" and verdicts[a_nominal]["trip_time_s"] > 15.0
    assert "tripped" not in verdicts[a_weak] and verdicts[a_weak]["passes"]


def test_the_experiments_plants_add_the_joint_corners_to_the_ones_asked_for():
    from elsd.cli import _plants
    from elsd.sim.corners import corners, joint_corners
    from plant_emulator.params import ARMATURE_VOLTAGE, load_params

    p = load_params()
    assert _plants(p, ARMATURE_VOLTAGE, False, None) is None            # the experiment's default
    only_joint = _plants(p, ARMATURE_VOLTAGE, False, 0.2)
    assert list(only_joint) == ["nominal", *(f"joint {n}" for n in joint_corners(p, 0.2))]
    both = _plants(p, ARMATURE_VOLTAGE, True, 0.3)
    assert len(both) == 8 + 16 and list(both)[:8] == list(corners(p))
    assert both["joint J_d x1.3 K_s x0.7 K_d x0.7 J_a x1.3"] == joint_corners(p, 0.3)["J_d x1.3 K_s x0.7 K_d x0.7 J_a x1.3"]

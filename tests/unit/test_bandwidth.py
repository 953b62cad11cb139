"""elsd experiment bandwidth and the closed-loop extra torque: the measurement on known signals,
small runs of the experiments (the full ones run from the CLI only)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from elsd.control import ControlOptions
from elsd.experiments import (
    SPEED_HEADROOM, bandwidth, closed_extra_scenario, compensation_both_ways, dual_ten_bandwidth,
    extra_torque, frequency_point,
)
from elsd.metrics import sine_fit, whole_periods
from elsd.sim.engine import SimSetup
from elsd.scenario import RATED_C, envelope_amplitude, get_scenario, rated_sine, speed_limited_amplitude
from elsd.schema import ConfigError
from plant_emulator.params import load_params

P = load_params()
STSMC = ("stsmc", {"q": 337.83778193196184, "Y1": 0.007010132798962406, "Y2": 18.11344994884187})
PID = ("pid", {"Kp": 0.5155823981031494, "Ki": 0.006044909092780619, "Kd": 0.0018430658389849085})


def test_sine_fit_over_whole_periods_ignores_offset_and_harmonics():
    dt, f = 1e-3, 7.0
    t = np.arange(5000) * dt
    y = 3.0 * np.sin(2 * math.pi * f * t + 0.7) + 2.0 + 0.8 * np.sin(2 * math.pi * 3 * f * t + 0.1)
    window = whole_periods(t.size, dt, f, 2.0)
    assert (window.stop - window.start) * dt * f == pytest.approx(round(2.0 * f))   # 14 periods
    amplitude, phase = sine_fit(t[window], y[window], f)
    assert amplitude == pytest.approx(3.0, rel=1e-9) and phase == pytest.approx(0.7, abs=1e-9)


def test_a_delayed_copy_of_the_reference_has_its_lag_and_amplitude():
    # the measurement itself on a known case: T = 1.05 T_ref delayed by 2 ms at 10 Hz
    dt, f = 1e-3, 10.0
    t = np.arange(3000) * dt
    ref = 100.0 * np.sin(2 * math.pi * f * t)
    torque = 105.0 * np.sin(2 * math.pi * f * (t - 0.002))
    w = whole_periods(t.size, dt, f, 1.0)
    (a_t, p_t), (a_r, p_r) = sine_fit(t[w], torque[w], f), sine_fit(t[w], ref[w], f)
    assert a_t / a_r == pytest.approx(1.05, rel=1e-9)
    assert math.degrees(p_r - p_t) == pytest.approx(360 * f * 0.002, rel=1e-9)     # 7.2 deg lag


def test_dual_ten_bandwidth_is_the_last_frequency_of_the_unbroken_run():
    ok, bad = {"dual_ten": True}, {"dual_ten": False}
    assert dual_ten_bandwidth([1, 5, 10, 20], [ok, ok, bad, ok]) == 5.0
    assert dual_ten_bandwidth([1, 5], [bad, ok]) == 0.0
    assert dual_ten_bandwidth([1, 5], [ok, {"tripped": "overspeed", "trip_time_s": 0.3}]) == 1.0


def test_speed_limited_amplitude_keeps_the_tracking_motor_at_its_rating():
    a = speed_limited_amplitude(P, 20.0)
    assert P.N * a * 2 * math.pi * 20.0 * (1 + RATED_C / P.K_s) == pytest.approx(P.speed_max)
    # 0.5 rad at full amplitude stops being possible above 11.37 Hz
    assert speed_limited_amplitude(P, 1.0) / 0.5 == pytest.approx(11.368, rel=1e-3)


def test_frequency_point_of_a_run_and_of_a_tripping_one():
    setup = SimSetup(rated_sine(1.0, 0.5, 3.0), P)
    point = frequency_point(setup, *STSMC, 1.0, 1.0)
    assert abs(point["amplitude_error_pct"]) < 1.0 and abs(point["phase_deg"]) < 1.0 and point["dual_ten"]
    # the GWO-PID on a plant with J_d x 0.7 limit-cycles; held at the motor's current limit
    # (issue 19) it no longer overspeeds, and the I2t monitor trips it (2.707 s, measured)
    from dataclasses import replace
    corner = setup.on(replace(P, J_d=0.7 * P.J_d))
    tripped = frequency_point(corner, *PID, 1.0, 1.0)
    assert tripped["tripped"] == "motor_overload" and 0.0 < tripped["trip_time_s"] < 3.0


def test_bandwidth_experiment_small_run(tmp_path):
    from dataclasses import replace
    plants = {"nominal": P, "J_d x0.7": replace(P, J_d=0.7 * P.J_d)}
    res = bandwidth(P, {"pid_gwo": PID}, "rated", tmp_path, frequencies=(1, 5, 15), settle_s=0.5,
                    measure_s=1.0, plants=plants)
    # the ratings envelope (docs/model.md section 6): the RMS motor torque binds from 6.62 Hz
    assert res["full_amplitude_limit_hz"] == pytest.approx(6.6238, rel=1e-4)
    assert res["amplitudes_rad"][:2] == [0.5, 0.5]
    assert res["amplitudes_rad"][2] == envelope_amplitude(P, 15) == pytest.approx(0.0973, rel=1e-3)
    assert res["amplitude_binding"] == ["cap", "cap", "rms_torque"]
    assert res["envelope_headroom"] == SPEED_HEADROOM == 0.9
    entry = res["controllers"]["pid_gwo"]
    assert 1.0 < entry["gain_margin_k1"] < 1.5                     # the issue's ~1.14
    nominal = entry["plants"]["nominal"]
    assert nominal["bandwidth_hz"] == 5.0                         # +6 % / 1.7 deg at 5 Hz
    assert all(p["max_motor_speed_rad_s"] <= P.speed_max for p in nominal["points"])
    # the J_d x0.7 corner overspeeded at every frequency until issue 19; held at the motor's
    # current limit with the power-normalised kappa it limit-cycles no more in these short runs
    # (measured: +8.3 % at 5 Hz, 15 Hz +80 % at 0.097 rad); the trip itself: the test above
    corner = entry["plants"]["J_d x0.7"]
    assert corner["bandwidth_hz"] == 5.0 and not any("tripped" in p for p in corner["points"])
    assert json.loads((tmp_path / "results.json").read_text()) == json.loads(json.dumps(res))
    text = (tmp_path / "results.md").read_text()
    assert "| GWO-PID | J_d x0.7 | 5 Hz | none |" in text
    assert (tmp_path / "bode.png").stat().st_size > 10_000


def test_bandwidth_refuses_the_thesis_set(tmp_path):
    with pytest.raises(ConfigError, match="only the rated set"):
        bandwidth(P, {"pid_gwo": PID}, "thesis", tmp_path)


def test_closed_loop_extra_torque_reports_suppression_against_the_open_loop(tmp_path):
    controllers = {"stsmc_gwo": STSMC, "stsmc_gwo+motion": (*STSMC, ControlOptions("motion"))}
    res = extra_torque(P, "rated", tmp_path, controllers=controllers, plants={"nominal": P})
    for f in ("1", "5", "10"):
        closed = res[f]["closed_loop"]
        for label in controllers:
            e = closed[label]["nominal"]
            assert e["open_loop_peak_nm"] == res[f]["total_peak_nm"]
            assert e["suppression"] == pytest.approx(1 - e["peak_nm"] / e["open_loop_peak_nm"])
            assert 0.0 < e["suppression"] < 1.0
    # motion compensation takes the 5 Hz peak from 58 to 15 N.m (measured)
    assert closed_peak(res, "5", "stsmc_gwo+motion") < 0.5 * closed_peak(res, "5", "stsmc_gwo")
    data = np.loadtxt(tmp_path / "extra_torque_closed_5hz.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(data[:, 1])) == pytest.approx(closed_peak(res, "5", "stsmc_gwo"), rel=1e-6)
    assert "Closed loop, T_ref = 0" in (tmp_path / "results.md").read_text()


@pytest.mark.parametrize("scenario_set", ["rated", "thesis"])
def test_the_closed_loop_extra_torque_scenario_says_what_it_runs_once(scenario_set):
    base = get_scenario(f"{scenario_set}-extra-10hz")
    closed = closed_extra_scenario(base, scenario_set)
    assert closed.loading_enabled and closed.limits == (scenario_set == "rated")
    assert closed.name == f"{scenario_set}-extra-closed-10hz"
    # the plot title: "closed loop, T_ref = 0, actuator follows ...", T_ref named once
    assert closed.description.startswith("closed loop, T_ref = 0, actuator follows")
    assert closed.description.count("T_ref") == 1 and "U_d" not in closed.description


def closed_peak(res, f, label):
    return res[f]["closed_loop"][label]["nominal"]["peak_nm"]


def test_the_cli_refuses_bandwidth_on_the_thesis_set_with_one_line(tmp_path, capsys):
    from elsd.cli import main
    assert main(["experiment", "bandwidth", "--set", "thesis", "--gains-dir", str(tmp_path / "g"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "only the rated set" in err[0]
    assert not (tmp_path / "o").exists()                # refused before any work


def test_compensation_both_ways_keeps_each_files_switches_and_adds_the_other_compensation():
    both = compensation_both_ways({"stsmc_gwo": STSMC, "pid_gwo": (*PID, ControlOptions("motion", "eso"))})
    assert list(both) == ["stsmc_gwo", "stsmc_gwo+motion", "pid_gwo", "pid_gwo+none"]
    assert both["stsmc_gwo"][2] == ControlOptions() and both["stsmc_gwo+motion"][2] == ControlOptions("motion")
    assert both["pid_gwo+none"][2] == ControlOptions("none", "eso")
    assert both["pid_gwo+none"][:2] == PID


def test_the_cli_runs_extra_torques_closed_loop_on_the_gains_dir_files(tmp_path, monkeypatch, capsys):
    """`--gains-dir` was ignored by extra-torque (its closed loop always ran the shipped files)."""
    from elsd import experiments
    from elsd.cli import main
    from elsd.gains import load_gain_file

    seen = {}

    def fake_extra_torque(params, scenario_set, out, controllers=None, plants=None, command=None):
        seen["controllers"], seen["plants"] = controllers, plants
        (out / "results.md").write_text("stub\n")
    monkeypatch.setitem(experiments.EXPERIMENTS, "extra-torque", fake_extra_torque)
    gains_dir = Path(experiments.__file__).parent.parent / "data" / "gains" / "nominal"
    assert main(["experiment", "extra-torque", "--gains-dir", str(gains_dir), "--out", str(tmp_path / "o")]) == 0
    nominal_stsmc = load_gain_file(gains_dir / "stsmc_gwo.yaml")
    assert seen["controllers"]["stsmc_gwo"][1] == nominal_stsmc.gains
    assert seen["controllers"]["stsmc_gwo+motion"][2].compensation == "motion"
    assert set(seen["controllers"]) == {"stsmc_gwo", "stsmc_gwo+motion", "pid_gwo", "pid_gwo+motion",
                                        "pid_zn", "pid_zn+motion"}
    assert main(["experiment", "extra-torque", "--out", str(tmp_path / "p")]) == 0
    assert seen["controllers"] is None                   # the default: the shipped files
    assert seen["plants"] is None                        # ... on the experiment's own corners
    assert main(["experiment", "extra-torque", "--joint", "0.2", "--out", str(tmp_path / "q")]) == 0
    assert len(seen["plants"]) == 8 + 16                 # the single corners and the joint ones

"""Ziegler-Nichols on the model, the tuner, and the elsd tune / experiment commands."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from elsd.cli import main
from elsd.gains import default_gain_path, load_gain_file
from elsd.schema import ConfigError
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from elsd.tune.tuner import ZN_SCENARIO, gain_file_cost, tune_gwo, tuning_bounds
from elsd.tune.zn import UltimateCycle, envelope_growth, ultimate_cycle, zn_pid_gains
from plant_emulator.params import ARMATURE_VOLTAGE, MOTOR_TORQUE, load_params

P = load_params()


def test_envelope_growth_of_synthetic_ringing():
    t = np.arange(0, 2, 1e-3)
    for sigma in (-3.0, 0.0, 2.0):
        rate, period = envelope_growth(np.exp(sigma * t) * np.sin(2 * np.pi * 7 * t), 1e-3)
        assert rate == pytest.approx(sigma, abs=0.05)
        assert period == pytest.approx(1 / 7, rel=0.01)


def test_ultimate_gain_is_the_stability_boundary_of_the_p_loop():
    setup = SimSetup(get_scenario(ZN_SCENARIO).with_(duration_s=2.0), P)
    cycle = ultimate_cycle(setup)

    def growth(kp):
        run = simulate_fast(setup, "pid", (kp, 0.0, 0.0))
        return envelope_growth(run.error[100:], setup.dt)[0] if math.isfinite(run.cost) else math.inf

    assert growth(0.97 * cycle.K_u) < 0.0 < growth(1.03 * cycle.K_u)
    assert 0.0 < cycle.P_u < 1.0


def test_zn_pid_rule_of_table_4_3():
    gains = zn_pid_gains(UltimateCycle(K_u=58.5, P_u=1.93, bisection_steps=0))
    # the thesis' Table 4.7: Kp = 35.1, Ti = 0.965, Td = 0.241
    assert gains["Kp"] == pytest.approx(35.1)
    assert gains["Kp"] / gains["Ki"] == pytest.approx(0.965)
    assert gains["Kd"] / gains["Kp"] == pytest.approx(0.24125)


def test_gwo_tuning_improves_on_the_initial_pack_and_stays_in_bounds():
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=2.0), P)
    # With the bench's protections on, 87 % of the default box trips (tripped runs cost +inf),
    # so a pack of 8 may start with no feasible agent; 54 % of this box is feasible (400
    # log-uniform agents).
    bounds = {"Kp": (1e-4, 1.0), "Ki": (1e-4, 15.0), "Kd": (1e-4, 1e-2)}
    result = tune_gwo(setup, "pid", agents=8, iterations=6, seed=3, bounds=bounds)
    lb, ub = tuning_bounds("pid", bounds)
    gains = np.array(list(result.gain_file.gains.values()))
    assert np.all(gains >= lb * (1 - 1e-12)) and np.all(gains <= ub * (1 + 1e-12))
    assert result.history[-1] < result.history[0]
    assert result.evaluations == 8 * 6
    assert simulate_fast(setup, "pid", result.gain_file.gains).cost == pytest.approx(result.gain_file.cost_value)


def test_bounds_override_is_checked_against_the_admissible_range():
    lb, ub = tuning_bounds("stsmc", {"q": (1e-4, 1000.0)})
    assert ub[0] == 1000.0
    with pytest.raises(ValueError, match="q = "):
        tuning_bounds("stsmc", {"q": (1e-4, 1e9)})
    with pytest.raises(ValueError, match="no gain 'Kp'"):
        tuning_bounds("stsmc", {"Kp": (1.0, 2.0)})


def test_tune_command_writes_a_loadable_gain_file_and_convergence_curve(tmp_path, capsys):
    out = tmp_path / "g.yaml"
    assert main(["tune", "--controller", "stsmc", "--agents", "4", "--iterations", "3",
                 "--seed", "5", "--quiet", "--out", str(out)]) == 0
    gf = load_gain_file(out, expect_controller="stsmc")
    assert gf.method == "gwo" and gf.seed == 5 and gf.period_s == 1e-3
    assert gf.plant_params_sha256 == P.digest and gf.scenario == "rated-sine-1hz"
    assert gf.robust is None                   # the nominal tune stays the default
    curve = np.loadtxt(tmp_path / "g.convergence.csv", delimiter=",", skiprows=1)
    assert curve.shape == (3, 3) and np.all(np.diff(curve[:, 1]) <= 0)    # iteration, best, feasible
    assert np.array_equal(curve[:, 2] == 1, np.isfinite(curve[:, 1]))
    assert (tmp_path / "g.convergence.png").stat().st_size > 1000


@pytest.mark.parametrize("argv,message", [
    (["tune", "--controller", "stsmc", "--method", "zn", "--out", "{d}/x.yaml"], "zn tunes a PID only"),
    (["tune", "--controller", "pid", "--out", "{d}/nowhere/x.yaml"], "does not exist"),
    (["tune", "--controller", "pid", "--bounds", "Kp=0:1e9", "--out", "{d}/x.yaml"], "Kp = 0:1e+09"),
    (["tune", "--controller", "pid", "--params", "{d}/missing.yaml", "--out", "{d}/x.yaml"], "missing.yaml"),
])
def test_tune_command_rejects_bad_input_with_exit_2(tmp_path, capsys, argv, message):
    argv = [a.replace("{d}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.yaml").exists()


def test_cli_typo_exits_2_with_usage():
    proc = subprocess.run([sys.executable, "-m", "elsd.cli", "tune", "--controller", "pid",
                           "--out", "x.yaml", "--agnets", "3"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "unrecognized arguments" in proc.stderr


@pytest.mark.parametrize("nominal", [False, True], ids=["robust", "nominal"])
def test_shipped_gain_files_load_and_match_the_shipped_parameters(nominal):
    for name in ("stsmc_gwo", "pid_gwo", "pid_zn"):
        gf = load_gain_file(default_gain_path(name, nominal), expect_controller=name.split("_")[0])
        assert gf.plant_params_sha256 == P.digest, f"{name} was tuned on another parameter set"
        # on its scenario, or for a robust file the risk over its set (tests/unit/test_robust_tune.py)
        assert gain_file_cost(gf, P) == pytest.approx(gf.cost_value, rel=1e-9)


def test_experiment_compare_writes_results_keyed_by_frequency_then_controller(tmp_path):
    assert main(["experiment", "compare", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results) == {"1", "5", "10"}
    for f, entry in results.items():
        assert set(entry) == {"stsmc_gwo", "pid_gwo", "pid_zn"}
        for name, metrics in entry.items():
            # a run the bench's protections stop is reported as tripped, as the engine says
            gf = load_gain_file(default_gain_path(name))
            run = simulate_fast(SimSetup(get_scenario(f"rated-sine-{f}hz"), P, options=gf.options),
                                gf.controller, gf.gains)
            if run.tripped:
                assert metrics == {"tripped": run.trip_name, "trip_time_s": run.t[-1]}
            else:
                assert metrics["iae"] > 0 and metrics["max_abs_error"] > 0
    assert (tmp_path / "tracking_1hz.png").exists() and (tmp_path / "compare_5hz.csv").exists()


def test_experiment_extra_torque_components_sum_to_the_total(tmp_path):
    assert main(["experiment", "extra-torque", "--out", str(tmp_path)]) == 0
    data = np.loadtxt(tmp_path / "extra_torque_1hz.csv", delimiter=",", skiprows=1)
    _, motion, friction, disturbance, total = data.T
    assert np.allclose(motion + friction + disturbance, total, atol=1e-6)
    assert np.max(np.abs(disturbance)) > 0.1          # the unknown disturbance is on here


def test_experiment_step_and_random_run(tmp_path):
    assert main(["experiment", "step", "--out", str(tmp_path / "s")]) == 0
    step = json.loads((tmp_path / "s" / "results.json").read_text())
    for name, v in step.items():
        gf = load_gain_file(default_gain_path(name))
        run = simulate_fast(SimSetup(get_scenario("rated-step"), P, options=gf.options), gf.controller, gf.gains)
        if run.tripped:         # the 100 N.m step overshot the 150 N.m torque limit
            assert v == {"tripped": run.trip_name, "trip_time_s": run.t[-1]}
        else:
            assert 0 < v["rise_time_s"] < 1.0
    assert main(["experiment", "random", "--out", str(tmp_path / "r")]) == 0


def test_shipped_torque_gain_files_load_for_the_torque_drive_and_reproduce_their_cost():
    for name in ("stsmc_gwo", "pid_gwo", "pid_zn"):
        path = default_gain_path(name, command=MOTOR_TORQUE)
        gf = load_gain_file(path, expect_controller=name.split("_")[0], expect_command=MOTOR_TORQUE)
        assert gf.plant_params_sha256 == P.digest, f"{name} was tuned on another parameter set"
        assert gain_file_cost(gf, P) == pytest.approx(gf.cost_value, rel=1e-9)
        with pytest.raises(ConfigError, match="gains tuned for motor_torque"):
            load_gain_file(path, expect_command=ARMATURE_VOLTAGE)

"""The drive's command quantity through the offline stack: gain units and bounds by quantity,
the gain file's `command_quantity` and its refusal in the wrong drive, SimSetup.command in both
engines, its protections, corners and gain margin, and the CLIs' --drive."""
import dataclasses

import numpy as np
import pytest
import yaml

from elsd import cli
from elsd.control import CONTROLLERS
from elsd.control.spec import TORQUE_PER_VOLT
from elsd.gains import default_gain_path, for_command, load_gain_file, require_command, write_gain_file
from elsd.scenario import TORQUE_INPUT, get_scenario
from elsd.schema import ConfigError
from elsd.sim.corners import corners
from elsd.sim.engine import (
    LIM_COMMAND, TRIP_COMMAND_LIMIT, TRIP_NONE, SimSetup, protection_trip, simulate_fast, simulate_reference,
)
from elsd.sim.margin import instability
from elsd.tune.tuner import tuning_bounds
from plant_emulator.params import ARMATURE_VOLTAGE, DRIVE_COMMANDS, MOTOR_TORQUE, load_params

P = load_params()
VOLTAGE_STSMC = load_gain_file(default_gain_path("stsmc_gwo"))
# the shipped voltage gains in a torque drive's units (T_m = K_d U_d): the same loop
TORQUE_GAINS = {k: v * (1.0 if k == "q" else P.K_d) for k, v in VOLTAGE_STSMC.gains.items()}


def torque_document(path=None):
    doc = yaml.safe_load(default_gain_path("stsmc_gwo").read_text())
    doc["command_quantity"] = MOTOR_TORQUE
    doc["gains"]["Y1"] = {"value": TORQUE_GAINS["Y1"], "unit": "N*m/(N*m/s)^0.5"}
    doc["gains"]["Y2"] = {"value": TORQUE_GAINS["Y2"], "unit": "N*m/s"}
    return doc


def write(tmp_path, doc, name="gains.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_gain_units_and_bounds_follow_the_command_quantity():
    for spec in CONTROLLERS.values():
        assert spec.gains_for(ARMATURE_VOLTAGE) == spec.gains
        for volt, torque in zip(spec.gains, spec.gains_for(MOTOR_TORQUE)):
            if volt.name == "q":            # the sliding surface's: no command in it
                assert torque == volt
                continue
            assert volt.unit.startswith("V") and torque.unit.startswith("N*m")
            assert torque.unit == volt.torque_unit
            for a, b in ((volt.tuning, torque.tuning), (volt.thesis, torque.thesis),
                         (volt.admissible, torque.admissible)):
                assert b == (a[0] * TORQUE_PER_VOLT, a[1] * TORQUE_PER_VOLT)
    assert TORQUE_PER_VOLT == P.K_d
    lb, ub = tuning_bounds("pid", command=MOTOR_TORQUE)
    assert list(ub) == [25.0 * 20, 15.0 * 20, 10.0 * 20]


def test_a_torque_gain_file_loads_in_its_units_and_round_trips(tmp_path):
    gf = load_gain_file(write(tmp_path, torque_document()), expect_controller="stsmc",
                        expect_command=MOTOR_TORQUE)
    assert gf.command_quantity == MOTOR_TORQUE and gf.gains == pytest.approx(TORQUE_GAINS, rel=1e-15)
    out = tmp_path / "again.yaml"
    write_gain_file(out, gf)
    doc = yaml.safe_load(out.read_text())
    assert list(doc)[:3] == ["schema", "controller", "command_quantity"]
    assert doc["gains"]["Y1"]["unit"] == "N*m/(N*m/s)^0.5" and doc["gains"]["q"]["unit"] == "1/s"
    assert load_gain_file(out) == gf


@pytest.mark.parametrize("change, words", [
    (lambda d: d.pop("command_quantity"), ["missing", "'command_quantity'"]),
    (lambda d: d.update(command_quantity="current"), ["'command_quantity'", "armature_voltage, motor_torque", "'current'"]),
    (lambda d: d["gains"]["Y1"].update(unit="V/(N*m/s)^0.5"), ["'gains.Y1.unit'", "'N*m/(N*m/s)^0.5'"]),
    (lambda d: d["gains"]["Y2"].update(value=300.0 * 20 + 1), ["'gains.Y2.value'", "[0.002, 6000]"]),
], ids=["missing", "unknown", "voltage_unit_in_torque_file", "beyond_torque_admissible"])
def test_torque_gain_file_mistakes_are_refused_in_one_line(tmp_path, change, words):
    doc = torque_document()
    change(doc)
    path = write(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_gain_file(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message
    for word in words:
        assert word in message


def test_a_file_for_the_other_drive_is_refused_naming_the_file_and_both_quantities(tmp_path):
    path = write(tmp_path, torque_document())
    with pytest.raises(ConfigError) as info:
        load_gain_file(path, expect_command=ARMATURE_VOLTAGE)
    assert str(info.value) == (f"{path}: gains tuned for motor_torque (a CiA 402 CST drive), "
                               f"the drive takes armature_voltage")
    voltage = default_gain_path("pid_gwo")
    with pytest.raises(ConfigError) as info:
        load_gain_file(voltage, expect_command=MOTOR_TORQUE)
    assert str(info.value) == (f"{voltage}: gains tuned for armature_voltage (the DBC drive), "
                               f"the drive takes motor_torque")
    require_command(VOLTAGE_STSMC, ARMATURE_VOLTAGE, "x")       # the right drive: nothing raised
    with pytest.raises(ConfigError, match="^here: gains tuned for armature_voltage"):
        require_command(VOLTAGE_STSMC, MOTOR_TORQUE, "here")
    with pytest.raises(ValueError, match="unknown command quantity"):
        load_gain_file(voltage, expect_command="volts")


def test_default_gain_paths_by_command_quantity():
    assert default_gain_path("pid_zn", command=ARMATURE_VOLTAGE) == default_gain_path("pid_zn")
    torque = default_gain_path("stsmc_gwo", command=MOTOR_TORQUE)
    assert torque.parent.name == "motor_torque" and torque.parent.parent == default_gain_path("pid_zn").parent
    with pytest.raises(ValueError, match="no nominal gain files"):
        default_gain_path("stsmc_gwo", nominal=True, command=MOTOR_TORQUE)


def test_every_shipped_voltage_gain_file_says_armature_voltage():
    for nominal in (False, True):
        for name in ("stsmc_gwo", "pid_gwo", "pid_zn"):
            gf = load_gain_file(default_gain_path(name, nominal), expect_command=ARMATURE_VOLTAGE)
            assert gf.command_quantity == ARMATURE_VOLTAGE


def test_sim_setup_for_a_torque_drive():
    sc = get_scenario("rated-sine-1hz")
    volt, torque = SimSetup(sc, P), SimSetup(sc, P, command=MOTOR_TORQUE)
    assert volt.command == ARMATURE_VOLTAGE and volt.flags == sc.flags
    assert torque.flags == sc.flags | TORQUE_INPUT
    # both drives' limit is the motor's peak torque T_m_max; the DBC drive's as T_m_max / K_d
    assert volt.u_max == P.T_m_max / P.K_d < P.U_d_max and torque.u_max == P.T_m_max
    assert volt.limits()[LIM_COMMAND] == P.T_m_max / P.K_d and torque.limits()[LIM_COMMAND] == P.T_m_max
    assert SimSetup(get_scenario("thesis-sine-1hz"), P, command=MOTOR_TORQUE).u_max == np.inf
    with pytest.raises(ValueError, match="unknown command quantity"):
        SimSetup(sc, P, command="torque")


def test_a_torque_command_at_the_limit_is_saturation_above_it_a_trip():
    lim = SimSetup(get_scenario("rated-step"), P, command=MOTOR_TORQUE).limits()
    assert protection_trip(0.0, P.T_m_max, 0.0, lim) == TRIP_NONE
    assert protection_trip(0.0, -P.T_m_max, 0.0, lim) == TRIP_NONE
    assert protection_trip(0.0, np.nextafter(P.T_m_max, np.inf), 0.0, lim) == TRIP_COMMAND_LIMIT


def test_fast_engine_matches_the_reference_on_the_torque_drive():
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=1.5), P, options=VOLTAGE_STSMC.options,
                     command=MOTOR_TORQUE)
    fast = simulate_fast(setup, "stsmc", TORQUE_GAINS)
    ref = simulate_reference(setup, "stsmc", TORQUE_GAINS)
    assert not fast.tripped
    scale = np.max(np.abs(ref.torque))
    assert np.max(np.abs(fast.torque - ref.torque)) <= 1e-9 * scale
    assert fast.cost == pytest.approx(ref.cost, rel=1e-9)
    assert np.max(np.abs(fast.command)) <= P.T_m_max


def test_the_same_loop_on_a_fast_current_loop_is_the_voltage_drives():
    """Gains times K_d on a torque drive with f_bw -> large: the voltage drive's run."""
    sc = get_scenario("rated-sine-1hz").with_(duration_s=2.0)
    volt = simulate_fast(SimSetup(sc, P, options=VOLTAGE_STSMC.options), "stsmc", VOLTAGE_STSMC.gains)
    fast = SimSetup(sc, dataclasses.replace(P, bandwidth=1e5), substep_s=1e-5, options=VOLTAGE_STSMC.options,
                    command=MOTOR_TORQUE)
    torque = simulate_fast(fast, "stsmc", TORQUE_GAINS)
    assert torque.cost == pytest.approx(volt.cost, rel=0.02)
    # in RMS: the shipped file's torque rate is the backward difference (filter none), whose
    # sample-to-sample noise differs between the two drives' current loops at the start (3.2 of
    # 19.4 N.m at one sample of the first 30 ms, 1.4 % of the command in RMS over the run)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))
    assert rms(torque.command - P.K_d * volt.command) < 0.05 * rms(torque.command)


def test_torque_drive_corners_move_its_torque_gain_and_the_margin_scan_scales_it():
    plants = corners(P, command=MOTOR_TORQUE)
    assert list(plants) == ["nominal", "J_d x0.7", "J_d x1.3", "K_s x0.7", "K_s x1.3",
                            "torque_gain x0.7", "torque_gain x1.3", "J_a x1.3"]
    assert plants["torque_gain x1.3"].loading_model(MOTOR_TORQUE)[0] == pytest.approx(
        1.3 * P.loading_model(MOTOR_TORQUE)[0], rel=1e-12)
    assert list(corners(P)) == [n.replace("torque_gain", "K_d") for n in plants]
    # on the torque drive K_d is not in the loop; its torque gain is: x 50 destabilizes it
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=2.0), P, options=VOLTAGE_STSMC.options,
                     command=MOTOR_TORQUE)
    assert instability(setup, "stsmc", TORQUE_GAINS, 1.0) is None
    assert instability(setup, "stsmc", TORQUE_GAINS, 50.0) is not None


def test_drive_option_maps_protocols_to_command_quantities():
    assert DRIVE_COMMANDS == {"dbc": ARMATURE_VOLTAGE, "cia402": MOTOR_TORQUE}
    for words in (["tune", "--controller", "pid", "--out", "x.yaml"], ["experiment", "compare", "--out", "o"]):
        assert cli.build_parser().parse_args(words).drive == "dbc"
        assert cli.build_parser().parse_args(words + ["--drive", "cia402"]).drive == "cia402"


def test_drive_option_typo_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["experiment", "compare", "--drive", "canopen", "--out", "o"])
    assert info.value.code == 2 and "--drive" in capsys.readouterr().err


def test_experiment_refuses_voltage_gains_for_a_torque_drive_before_writing(tmp_path, capsys):
    gains = tmp_path / "gains"
    gains.mkdir()
    for name in ("stsmc_gwo", "pid_gwo", "pid_zn"):
        (gains / f"{name}.yaml").write_text(default_gain_path(name).read_text())
    out = tmp_path / "out"
    assert cli.main(["experiment", "compare", "--drive", "cia402", "--gains-dir", str(gains),
                     "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gains tuned for armature_voltage" in err and "stsmc_gwo.yaml" in err
    assert not out.exists()


def test_drive_model_gives_the_loading_model_limit_and_lag_of_a_drive():
    from elsd.control import drive_model
    volt, torque = drive_model(P), drive_model(P, MOTOR_TORQUE)
    assert volt == (P.loading_model(), P.T_m_max / P.K_d, 0.0)
    assert torque.loading_model == P.loading_model(MOTOR_TORQUE) and torque.u_max == P.T_m_max
    assert torque.drive_lag_s == pytest.approx(1.0 / (2.0 * np.pi * P.bandwidth), rel=1e-15)


def test_the_command_is_led_by_the_drive_lag_and_not_without_one():
    """u_sent = u + (u - u_prev) tau/dt: the mean torque of a first-order lag over the period is
    then u (to first order in tau/dt); without a lag the law's command goes out unchanged."""
    from elsd.control import Controller, drive_model
    model = drive_model(P, MOTOR_TORQUE)
    led = Controller("pid", (1.0, 0.0, 0.0), model.loading_model, 1e3, 1e-3, drive_lag_s=model.drive_lag_s)
    plain = Controller("pid", (1.0, 0.0, 0.0), model.loading_model, 1e3, 1e-3)
    same = Controller("pid", (1.0, 0.0, 0.0), model.loading_model, 1e3, 1e-3, drive_lag_s=0.0)
    a = model.drive_lag_s / 1e-3
    previous = 0.0
    for k, t_ref in enumerate([0.0, 5.0, 5.0, 5.0, -2.0, 7.0, 7.0]):
        u = plain.step(0.0, t_ref, 0.0, 0.0)
        assert same.step(0.0, t_ref, 0.0, 0.0) == u
        assert led.step(0.0, t_ref, 0.0, 0.0) == pytest.approx(u + a * (u - previous), rel=1e-12, abs=1e-12)
        previous = u


def test_the_led_command_brings_the_current_loops_mean_torque_near_the_laws_command():
    """The mean motor torque over each period against the command the law meant, a step
    sequence: led, what is left is of second order in tau/dt (the led command's own lag into
    the next period); unled, each step loses tau/dt of itself."""
    from plant_emulator.model import Plant
    a = P.command_lag_s(MOTOR_TORQUE) / 1e-3
    worst = {}
    for lead in (True, False):
        plant = Plant(P, substep_s=1e-6, flags=TORQUE_INPUT)
        previous, worst[lead] = 0.0, 0.0
        for u in (0.0, 10.0, 10.0, -4.0, 3.0, 3.0):
            sent = u + a * (u - previous) if lead else u
            samples = []
            for _ in range(1000):
                plant.advance(sent, 0.0, 0.0, 0.0, 1e-6)
                samples.append(plant.motor_torque)
            worst[lead] = max(worst[lead], abs(np.mean(samples) - u))
            previous = u
    assert worst[False] > 0.9 * a * 14.0          # the largest step, 10 -> -4 N*m
    assert worst[True] < 0.3 * worst[False]


def test_experiment_compare_on_the_torque_drive_runs_the_torque_files(tmp_path):
    import json
    assert cli.main(["experiment", "compare", "--drive", "cia402", "--out", str(tmp_path / "o")]) == 0
    results = json.loads((tmp_path / "o" / "results.json").read_text())
    zn = load_gain_file(default_gain_path("pid_zn", command=MOTOR_TORQUE))
    assert results["1"]["pid_zn"]["iae"] == pytest.approx(zn.cost_value, rel=1e-9)     # tuned on rated-sine-1hz
    # the thesis motor's 350 N*m peak follows the rated 10 Hz sine: the GWO-tuned runs do not
    # trip (30 N*m tripped them all); the Ziegler-Nichols PID still does
    tripped = sorted(name for name, entry in results["10"].items() if "tripped" in entry)
    assert "stsmc_gwo" not in tripped and "pid_gwo" not in tripped, tripped
    header = (tmp_path / "o" / "compare_1hz.csv").read_text().splitlines()[0]
    assert "command_stsmc_gwo_nm" in header and "_v," not in header


def test_gains_converted_for_the_torque_drive_run_the_same_loop_within_the_lag():
    """for_command scales the gains that multiply into the command by K_d: on the torque drive
    (current loop lag compensated) the shipped STSMC's 1 Hz IAE stays within 10 % of the voltage
    drive's, and converting back gives the file's gains."""
    params, voltage = P, VOLTAGE_STSMC
    torque = for_command(voltage, MOTOR_TORQUE, params.K_d)
    assert torque.command_quantity == MOTOR_TORQUE and torque.gains["q"] == voltage.gains["q"]
    assert torque.gains["Y1"] == pytest.approx(params.K_d * voltage.gains["Y1"])
    back = for_command(torque, ARMATURE_VOLTAGE, params.K_d)
    assert back.gains == pytest.approx(voltage.gains)
    scenario = get_scenario("rated-sine-1hz")
    costs = [simulate_fast(SimSetup(scenario, params, options=g.options, command=g.command_quantity),
                           "stsmc", g.gains).cost for g in (voltage, torque)]
    assert costs[1] == pytest.approx(costs[0], rel=0.10), costs

"""The torque-commanded loading drive (a CiA 402 drive in cyclic synchronous torque mode): the
current loop as a first-order lag, its limit, its loading model, and the voltage drive it
reduces to as the bandwidth grows (docs/model.md, "Torque input")."""
import dataclasses
import math

import pytest
import yaml

from elsd.schema import ConfigError
from elsd.scenario import ALL_EFFECTS, FRICTION, LIMITS, TORQUE_INPUT
from plant_emulator.model import X_T_M, Plant
from plant_emulator.params import (
    ARMATURE_VOLTAGE, COMMAND_QUANTITIES, DEFAULT_PATH, MOTOR_TORQUE, check_command, load_params,
)

P = load_params()


def test_command_quantities_are_the_two_drives():
    assert COMMAND_QUANTITIES == (ARMATURE_VOLTAGE, MOTOR_TORQUE) == ("armature_voltage", "motor_torque")
    assert TORQUE_INPUT & ALL_EFFECTS == 0      # the drive, not an effect a scenario switches


def test_shipped_current_drive_is_the_emulated_cst_drive():
    assert P.bandwidth == 1000.0
    assert P.T_m_max == 350.0       # 0x6072 350 % of 0x6076 100 N*m (thesis Table 3.2)


@pytest.mark.parametrize("bandwidth", [50.0, 1000.0])
def test_motor_torque_step_response_is_first_order_with_the_bandwidth(bandwidth):
    plant = Plant(dataclasses.replace(P, bandwidth=bandwidth), substep_s=1e-4, flags=TORQUE_INPUT)
    dt = 1e-4
    for k in range(1, 31):
        plant.advance(10.0, 0.0, 0.0, 0.0, dt)
        expected = 10.0 * (1.0 - math.exp(-2.0 * math.pi * bandwidth * k * dt))
        assert plant.motor_torque == pytest.approx(expected, rel=1e-12)
    # the time constant: 63.2 % after 1 / (2 pi f_bw), whatever the period is cut into
    plant = Plant(dataclasses.replace(P, bandwidth=bandwidth), substep_s=1e-5, flags=TORQUE_INPUT)
    plant.advance(10.0, 0.0, 0.0, 0.0, 1.0 / (2.0 * math.pi * bandwidth))
    assert plant.motor_torque == pytest.approx(10.0 * (1.0 - math.exp(-1.0)), rel=1e-9)


def test_motor_torque_target_is_clamped_to_t_m_max_under_limits():
    limited = Plant(P, flags=TORQUE_INPUT | LIMITS)
    limited.advance(1e3, 0.0, 0.0, 0.0, 0.05)        # 50 time constants: settled
    assert limited.motor_torque == pytest.approx(P.T_m_max, rel=1e-9)
    free = Plant(P, flags=TORQUE_INPUT)
    free.advance(1e3, 0.0, 0.0, 0.0, 0.05)
    assert free.motor_torque == pytest.approx(1e3, rel=1e-9)


def test_voltage_drive_reports_k_d_times_the_voltage_applied():
    plant = Plant(P, flags=LIMITS)
    assert plant.motor_torque == 0.0
    plant.advance(2.0, 0.0, 0.0, 0.0, 1e-3)
    assert plant.motor_torque == P.K_d * 2.0
    plant.advance(1e4, 0.0, 0.0, 0.0, 1e-3)         # clipped to the current limit T_m_max / K_d
    assert plant.motor_torque == pytest.approx(P.T_m_max, rel=1e-12)


def _worst_gap(bandwidth, substep_s):
    """max |T_torque drive - T_voltage drive| and the peak |T| over a 5 Hz torque command of
    20 N*m (U_d = T_cmd / K_d on the voltage drive), the actuator moving, friction on."""
    torque = Plant(dataclasses.replace(P, bandwidth=bandwidth), substep_s, flags=TORQUE_INPUT | FRICTION)
    volt = Plant(P, substep_s, flags=FRICTION)
    worst = peak = 0.0
    for k in range(400):
        t_cmd = 20.0 * math.sin(2 * math.pi * 5 * k * 1e-3)
        theta = 0.1 * math.sin(2 * math.pi * k * 1e-3)
        a = torque.advance(t_cmd, theta, 0.0, 0.0, 1e-3)
        b = volt.advance(t_cmd / P.K_d, theta, 0.0, 0.0, 1e-3)
        worst, peak = max(worst, abs(a - b)), max(peak, abs(b))
    return worst, peak


def test_fast_current_loop_matches_the_voltage_drive_commanded_t_cmd_over_k_d():
    """As f_bw grows the lag vanishes: T_cmd on the torque drive is U_d = T_cmd / K_d on the
    voltage drive; the gap shrinks as 1/f_bw (the lag's time constant)."""
    fast, peak = _worst_gap(1e5, 1e-5)
    assert fast < 1e-4 * peak
    shipped, _ = _worst_gap(P.bandwidth, 1e-5)
    assert shipped > 50 * fast          # 100x the bandwidth, 100x less gap (less the rounding)


def test_torque_state_appended_and_untouched_by_the_voltage_kernel_inputs():
    plant = Plant(P, flags=TORQUE_INPUT)
    assert plant.x.shape == (X_T_M + 1,)
    plant.advance(5.0, 0.0, 0.0, 0.0, 1e-3)
    assert plant.x[X_T_M] == plant.motor_torque > 0.0


def test_loading_model_for_torque_input_changes_only_k1():
    volt, torque = P.loading_model(ARMATURE_VOLTAGE), P.loading_model(MOTOR_TORQUE)
    assert volt == P.loading_model()
    assert torque[0] == pytest.approx(P.K_s / (P.N * P.J_d), rel=1e-15)
    assert volt[0] == pytest.approx(P.K_d * torque[0], rel=1e-15)
    assert torque[1:] == volt[1:]


def test_command_limit_by_quantity():
    # both drives' limit is the motor's peak torque; the DBC drive's in volts, below U_d_max here
    assert P.command_limit() == P.command_limit(ARMATURE_VOLTAGE) == min(P.U_d_max, P.T_m_max / P.K_d) == 17.5
    assert P.command_limit(MOTOR_TORQUE) == P.T_m_max


def test_unknown_command_quantity_is_refused():
    with pytest.raises(ValueError, match="unknown command quantity 'volts'"):
        P.loading_model("volts")
    with pytest.raises(ValueError, match="unknown command quantity"):
        check_command("torque")
    assert check_command(MOTOR_TORQUE) == MOTOR_TORQUE


def test_parameter_file_without_current_drive_is_refused(tmp_path):
    doc = yaml.safe_load(DEFAULT_PATH.read_text())
    del doc["current_drive"]
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"p.yaml: group 'current_drive' is missing"):
        load_params(path)
    doc = yaml.safe_load(DEFAULT_PATH.read_text())
    doc["current_drive"]["bandwidth"]["unit"] = "rad/s"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"current_drive.bandwidth"):
        load_params(path)

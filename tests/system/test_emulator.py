"""The plant emulator: the bench's CAN nodes as the daemon sees them over the bus.

In-process tests drive a `Bench` directly or over python-can's `virtual` bus, with the clock
given by the test; the cross-process tests run `plant-emulator` and a hub of the unix bus.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from elsd.bus import open_bus
from elsd.control import ControlOptions, Controller, actuator_model
from elsd.gains import default_gain_path, load_gain_file
from elsd.protocol import Receiver, Transmitter, default_protocol
from elsd.protocol.codec import CRC8_TABLE
from elsd.reference import BandLimitedRandom
from elsd.sim.engine import SimSetup, sensed_torque, simulate_fast, simulate_reference
from elsd.scenario import (
    SIG_DDT_REF, SIG_DT_REF, SIG_NOISE, SIG_OMEGA_REF, SIG_T_DIST, SIG_T_REF, SIG_THETA_REF, get_scenario,
)
from plant_emulator.config import DEFAULT_PATH, load_config
from plant_emulator.model import ALL_EFFECTS, X_OMEGA_A, X_THETA_A, Plant
from plant_emulator.node import Bench, Disturbance
from elsd.schema import ConfigError
from plant_emulator.params import load_params
from tests.support.cia402_master import stop_process

PROTOCOL = default_protocol()
RUNNING = PROTOCOL.enum("HEARTBEAT", "STATE").RUNNING
STATE = PROTOCOL.enum("DRIVE_STATUS", "STATE")
MODE = PROTOCOL.enum("SYNC", "DRIVE_MODE")
VOLTAGE, FAULT_RESET = MODE.VOLTAGE, MODE.FAULT_RESET
PARAMS = load_params()
DT = 1e-3


class Daemon:
    """The daemon's side of the protocol, reduced to what a test needs."""

    def __init__(self):
        self.tx = Transmitter()

    def sync(self, cycle, u_d=0.0, enable=1, mode=VOLTAGE):
        return self.tx.encode("SYNC", {"CYCLE": cycle & 0xFFFF, "DRIVE_MODE": mode,
                                       "DRIVE_ENABLE": enable, "U_D": u_d})

    def act(self, cycle, theta=0.0, omega=0.0, enable=1):
        return self.tx.encode("ACT_CMD", {"COUNTER": cycle & 0x0F, "ACT_ENABLE": enable,
                                          "THETA_A_REF": theta, "OMEGA_A_REF": omega})

    def heartbeat(self, state=RUNNING):
        return self.tx.encode("HEARTBEAT", {"STATE": state})

    def estop(self):
        return self.tx.encode("ESTOP_ELSD", {"SOURCE_NODE": 1, "REASON": 1})


def bench(mode="real-time", **changes):
    sent: list[can.Message] = []
    config = dataclasses.replace(load_config(), mode=mode, **changes)
    return Bench(config, sent.append), sent


def decoded(frames):
    rx = Receiver()
    return [rx.decode(f) for f in frames]


def with_bad_crc(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=msg.dlc,
                       data=bytes([msg.data[0] ^ 0x01]) + bytes(msg.data[1:]))


def with_crc(frame_id: int, data: bytearray) -> can.Message:
    """A frame with a correct E2E CRC over whatever payload the test built."""
    crc = CRC8_TABLE[CRC8_TABLE[0xFF ^ (frame_id & 0xFF)] ^ (frame_id >> 8)]
    for byte in data[1:]:
        crc = CRC8_TABLE[crc ^ byte]
    data[0] = crc ^ 0xFF
    return can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=len(data), data=data)


# -- loading drive: watchdog, e-stop, enable -----------------------------------------------------

def enabled_bench(u_d=0.1, **changes):
    b, sent = bench(**changes)
    d = Daemon()
    b.on_frame(d.heartbeat(), 0.0)
    b.on_frame(d.act(0), 0.0005)
    b.on_frame(d.sync(0, u_d), 0.001)
    assert b.drive.state == STATE.ENABLED and b.drive.output_v == pytest.approx(u_d)
    return b, sent, d


def test_watchdog_zeroes_the_drive_output_and_latches_its_fault_at_the_timeout():
    b, sent, d = enabled_bench(u_d=0.1)
    timeout = b.config.watchdog_timeout_s
    b.advance_to(0.001 + timeout - 1e-4)
    assert b.drive.output_v == pytest.approx(0.1) and not b.drive.faults
    b.advance_to(0.001 + timeout + 1e-3)
    assert b.drive.output_v == 0.0 and b.drive.state == STATE.FAULT
    b.on_frame(d.sync(1, 0.1), 0.001 + timeout + 1e-3)
    status = decoded(sent[-3:])[1]
    assert status.name == "DRIVE_STATUS" and status.signals["FAULT_WATCHDOG"] == 1
    assert status.signals["STATE"] == STATE.FAULT and b.drive.output_v == 0.0


def test_watchdog_cuts_the_output_at_its_exact_instant_in_plant_time():
    b, _, _ = enabled_bench(u_d=0.1)
    deadline = 0.001 + b.config.watchdog_timeout_s
    b.advance_to(0.05)
    reference = Plant(PARAMS, b.config.substep_s, ALL_EFFECTS)
    reference.advance(0.0, 0.0, 0.0, 0.0, 0.001)
    reference.advance(b.drive.command_v, 0.0, 0.0, 0.0, deadline - 0.001)
    reference.advance(0.0, 0.0, 0.0, 0.0, 0.05 - deadline)
    assert np.allclose(b.plant.x, reference.x, rtol=1e-9, atol=1e-12)


def test_a_cycle_gap_of_more_than_three_trips_the_watchdog():
    b, _, d = enabled_bench()
    b.on_frame(d.sync(4, 0.1), 0.002)
    assert "FAULT_WATCHDOG" in b.drive.faults and b.drive.output_v == 0.0


def test_the_cycle_gap_a_drive_tolerates_is_its_setting():
    b, _, d = enabled_bench(max_cycle_gap=10)
    b.on_frame(d.sync(10, 0.1), 0.002)          # a jump of 10: tolerated
    assert not b.drive.faults and b.drive.output_v == 0.1
    b.on_frame(d.sync(21, 0.1), 0.003)          # of 11: not
    assert "FAULT_WATCHDOG" in b.drive.faults and b.drive.output_v == 0.0


def test_lock_step_holds_the_command_over_a_lost_sync_and_counts_the_period():
    (b, _), d = bench("lock-step"), Daemon()
    b.on_frame(d.heartbeat(), 0.0)
    b.on_frame(d.sync(0, 0.05), 0.0)
    b.on_frame(d.sync(1, 0.05), 0.0)
    b.on_frame(d.sync(3, 0.05), 0.0)          # SYNC(2) lost: its period runs with the held command
    reference = Plant(PARAMS, b.config.substep_s, ALL_EFFECTS)
    for _ in range(3):
        reference.advance(0.05, 0.0, 0.0, 0.0, DT)
    assert b.t == pytest.approx(3 * DT) and np.array_equal(b.plant.x, reference.x)
    assert b.drive.state == STATE.ENABLED and b.summary()["lockstep_periods_missed"] == 1


def test_lock_step_watchdog_counts_in_periods():
    (b, _), d = bench("lock-step", watchdog_timeout_s=0.0025), Daemon()
    b.on_frame(d.heartbeat(), 0.0)
    b.on_frame(d.sync(0, 0.05), 0.0)
    b.on_frame(d.sync(1, 0.05), 0.0)
    b.on_frame(d.sync(4, 0.05), 0.0)          # SYNC(2), SYNC(3) lost: 3 ms between commands > 2.5 ms
    assert "FAULT_WATCHDOG" in b.drive.faults and b.drive.output_v == 0.0


def test_estop_zeroes_the_output_and_latches_until_a_fault_reset_after_the_stop_is_gone():
    b, sent, d = enabled_bench(u_d=0.1)
    b.on_frame(d.estop(), 0.010)
    assert b.drive.output_v == 0.0 and b.drive.state == STATE.FAULT
    b.on_frame(d.sync(1, 0.1), 0.011)
    assert b.drive.output_v == 0.0 and "FAULT_ESTOP" in b.drive.faults
    b.on_frame(d.heartbeat(), 0.1)
    b.on_frame(d.sync(2, 0.0, enable=0, mode=FAULT_RESET), 0.1)   # the stop may still repeat
    assert "FAULT_ESTOP" in b.drive.faults
    b.on_frame(d.heartbeat(), 0.3)
    b.on_frame(d.sync(3, 0.0, enable=0, mode=FAULT_RESET), 0.3)   # 290 ms without an ESTOP
    assert b.drive.state == STATE.DISABLED and b.drive.output_v == 0.0
    b.on_frame(d.sync(4, 0.07), 0.301)
    assert b.drive.state == STATE.ENABLED and b.drive.output_v == pytest.approx(0.07)
    assert decoded(sent[-3:])[1].signals["FAULT_ESTOP"] == 0


def test_estop_also_stops_the_actuator_until_the_reset():
    b, _, d = enabled_bench()
    b.on_frame(d.act(1, theta=0.2), 0.0015)
    b.on_frame(d.sync(1, 0.0), 0.002)
    assert b.actuator.reference(0.002) == pytest.approx((0.2, 0.0))
    b.on_frame(d.estop(), 0.003)
    b.on_frame(d.act(2, theta=0.3), 0.0035)
    b.on_frame(d.sync(2, 0.0), 0.004)
    assert b.actuator.reference(0.004) == (b.actuator.hold_rad, 0.0)
    b.on_frame(d.heartbeat(), 0.3)
    b.on_frame(d.act(3, theta=0.3), 0.3)
    b.on_frame(d.sync(3, 0.0, enable=0, mode=FAULT_RESET), 0.3)
    assert b.actuator.reference(0.3) == pytest.approx((0.3, 0.0))


def test_the_drive_enables_only_while_the_daemon_heartbeat_says_running():
    (b, _), d = bench(), Daemon()
    b.on_frame(d.sync(0, 0.1), 0.0)
    assert b.drive.state == STATE.DISABLED and b.drive.output_v == 0.0
    b.on_frame(d.heartbeat(RUNNING - 1), 0.001)
    b.on_frame(d.sync(1, 0.1), 0.001)
    assert b.drive.state == STATE.DISABLED
    b.on_frame(d.heartbeat(), 0.002)
    b.on_frame(d.sync(2, 0.1), 0.002)
    assert b.drive.state == STATE.ENABLED and b.drive.output_v == pytest.approx(0.1)


def test_a_lost_heartbeat_trips_the_watchdog():
    b, _, d = enabled_bench()
    for k in range(1, 600):
        b.on_frame(d.sync(k, 0.1), 0.001 * (k + 1))
    assert "FAULT_WATCHDOG" in b.drive.faults     # the heartbeat came at 0, the limit is 0.5 s


# -- answers and bad frames ------------------------------------------------------------------------

def test_the_emulator_answers_each_sync_with_the_three_frames_with_valid_e2e():
    channel = f"emu-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as daemon_bus, \
         can.Bus(interface="virtual", channel=channel) as emulator_bus:
        config = dataclasses.replace(load_config(), mode="lock-step")
        b = Bench(config, emulator_bus.send)
        d, rx = Daemon(), Receiver()
        for k in range(20):
            daemon_bus.send(d.act(k, theta=0.01 * k))
            daemon_bus.send(d.sync(k, 0.0))
            while (msg := emulator_bus.recv(0.0)) is not None:
                b.on_frame(msg, 0.0)
            answers = [rx.decode(daemon_bus.recv(1.0)) for _ in range(3)]
            assert all(a is not None for a in answers), rx.counts
            assert [a.name for a in answers] == ["TORQUE", "DRIVE_STATUS", "ACT_FB"]
            assert {a.counter for a in answers} == {k % 16}
        assert rx.counts.dropped() == 0 and rx.counts.accepted == 60
        assert b.summary()["actuator"]["commands_applied"] == 20


def _out_of_range_u_d(d: Daemon) -> can.Message:
    spec = PROTOCOL.by_name["SYNC"]
    u_d = next(f for f in spec.fields if f.name == "U_D")
    good = d.sync(2, 0.0)
    payload = int.from_bytes(good.data, "little")
    payload &= ~(u_d.mask << u_d.shift)
    payload |= ((u_d.raw_max + 1) & u_d.mask) << u_d.shift        # 150.00002 V
    return with_crc(spec.frame_id, bytearray(payload.to_bytes(spec.length, "little")))


@pytest.mark.parametrize("kind, corrupt", [
    ("bad_checksum", lambda d, good: with_bad_crc(good)),
    ("repeated_counter", lambda d, good: d.sync(1, 0.99)),
    ("wrong_length", lambda d, good: with_crc(good.arbitration_id, bytearray(good.data[:-1]))),
    ("out_of_range", lambda d, good: _out_of_range_u_d(d)),
])
def test_a_bad_sync_is_dropped_counted_and_leaves_the_applied_command(kind, corrupt):
    b, sent, d = enabled_bench(u_d=0.1)
    b.on_frame(d.sync(1, 0.12), 0.002)
    answered = len(sent)
    b.on_frame(corrupt(d, d.sync(2, 0.99)), 0.003)
    assert b.drive.output_v == pytest.approx(0.12) and b.drive.state == STATE.ENABLED
    assert len(sent) == answered                     # a dropped SYNC is not answered
    summary = b.summary()["frames"]
    assert summary["dropped_by_kind"][kind] == 1 and summary["dropped"] == 1
    b.on_frame(d.sync(3, 0.12), 0.004)
    assert decoded(sent[-3:])[1].signals["FAULT_BAD_CMD"] == 1


def test_bad_actuator_commands_are_dropped_and_the_last_one_holds():
    b, _, d = enabled_bench()
    b.on_frame(d.act(1, theta=0.1), 0.0015)
    b.on_frame(d.sync(1), 0.002)
    b.on_frame(with_bad_crc(d.act(2, theta=0.4)), 0.0025)
    b.on_frame(d.sync(2), 0.003)
    assert b.actuator.reference(0.003) == pytest.approx((0.1, 0.0))
    assert b.summary()["actuator"]["commands_missed"] == 1


# -- plant inputs ------------------------------------------------------------------------------------

def test_the_disturbance_is_the_scenarios_band_limited_random_signal():
    t = np.arange(0, 2000) * DT
    expected = BandLimitedRandom(PARAMS.rms, PARAMS.f_low, PARAMS.f_high, int(PARAMS.seed)).sample(t)[0]
    disturbance = Disturbance(PARAMS)
    got = np.array([disturbance(tk) for tk in t])
    assert np.max(np.abs(got - expected)) < 1e-12 * PARAMS.rms


def test_the_actuator_follows_its_profile_and_ignores_act_cmd_when_configured():
    profile = load_config().profile
    (b, _), d = bench("lock-step", actuator_source="profile"), Daemon()
    b.on_frame(d.act(0, theta=0.3), 0.0)
    b.on_frame(d.sync(0), 0.0)
    w = 2 * math.pi * profile.frequency_hz
    assert b.actuator.reference(0.1) == pytest.approx(
        (profile.amplitude_rad * math.sin(w * 0.1), profile.amplitude_rad * w * math.cos(w * 0.1)))


# -- lock-step over the bus against the offline engine ---------------------------------------------

def _start(args, **kwargs):
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


@pytest.fixture
def hub():
    channel = f"@els-emu-test-{uuid.uuid4().hex[:12]}"
    process = _start(["-m", "elsd.bus.hub", "--path", channel])
    assert process.stdout.readline().strip() == f"ready {channel}"
    yield channel
    stop_process(process)


EMULATOR = [Path(sys.executable).with_name("plant-emulator")]


def _emulator(channel, tmp_path, config: dict, *extra):
    path = tmp_path / "emulator.yaml"
    path.write_text(yaml.safe_dump(config))
    process = subprocess.Popen(
        [*map(str, EMULATOR), "--config", str(path), "--bus-interface", "unix",
         "--bus-channel", channel, "--summary", str(tmp_path / "summary.json"), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stderr.readline()
    assert "plant-emulator:" in line and process.poll() is None, line + process.stderr.read()
    return process


def _await_answers(bus, rx, cycle, timeout=10.0):
    """The three answers to SYNC(cycle): {name: signals}."""
    got = {}
    end = time.monotonic() + timeout
    while len(got) < 3:
        msg = bus.recv(max(0.0, end - time.monotonic()))
        assert msg is not None, f"no answer to SYNC({cycle}), got {sorted(got)}"
        record = rx.decode(msg)
        if record is not None and record.counter == cycle % 16:
            got[record.name] = record.signals
    return got


def _step(ctrl: Controller, sig, k: int, torque: float, theta_a: float, omega_a: float) -> float:
    """The controller on the samples of period k, as the daemon's loop calls it: the torque and
    the encoder at t_k, the profile's references for this period and the two after it."""
    k1, k2 = min(k + 1, sig.shape[1] - 1), min(k + 2, sig.shape[1] - 1)
    return ctrl.step(torque, sig[SIG_T_REF, k], sig[SIG_DT_REF, k], sig[SIG_DDT_REF, k], theta_a,
                     omega_a, sig[SIG_THETA_REF, k], sig[SIG_OMEGA_REF, k], sig[SIG_THETA_REF, k1],
                     sig[SIG_OMEGA_REF, k1], sig[SIG_THETA_REF, k2], sig[SIG_OMEGA_REF, k2])


def drive_lock_step(bus, setup: SimSetup, controller, enable):
    """A minimal daemon: per cycle ACT_CMD(k), SYNC(k) with the command computed from the
    answers to SYNC(k-1), then the answers to SYNC(k). Returns the torque trace."""
    sig = setup.signals()
    d, rx = Daemon(), Receiver()
    ctrl = None if controller is None else _controller(setup, controller)
    torque = np.zeros(sig.shape[1])
    u = 0.0
    for k in range(sig.shape[1]):
        if k % 100 == 0:
            bus.send(d.heartbeat())
        bus.send(d.act(k, sig[SIG_THETA_REF, k], sig[SIG_OMEGA_REF, k]))
        bus.send(d.sync(k, u, enable=enable))
        answers = _await_answers(bus, rx, k)
        torque[k] = answers["TORQUE"]["T_S"]
        if ctrl is not None:
            u = _step(ctrl, sig, k, torque[k], answers["ACT_FB"]["THETA_A"], answers["ACT_FB"]["OMEGA_A"])
    assert rx.counts.dropped() == 0
    return torque


def _controller(setup: SimSetup, name: str) -> Controller:
    # the nominal files: each case sets its own switches (the shipped robust files carry theirs)
    gains = load_gain_file(default_gain_path(f"{name}_gwo", nominal=True)).gains
    return Controller(name, gains, PARAMS.loading_model(), setup.u_max, setup.dt,
                      options=setup.options, actuator=actuator_model(PARAMS))


def _via_dbc(message: str, signal: str, value: float) -> float:
    """What `value` is after encoding and decoding: rounded to the signal's DBC step."""
    f = next(f for f in PROTOCOL.by_name[message].fields if f.name == signal)
    return round((value - f.offset) / f.scale) * f.scale + f.offset


def offline_through_the_dbc(setup: SimSetup, controller) -> np.ndarray:
    """simulate_reference's loop (one period of transport delay on U_d), the torque sensor's
    noise and step included, with every value that crosses the bus rounded to its DBC step."""
    sig = setup.signals()
    plant = Plant(PARAMS, setup.substep_s, setup.scenario.flags)
    ctrl = None if controller is None else _controller(setup, controller)
    torque = np.zeros(sig.shape[1])
    u_applied = 0.0                                 # the command computed one period earlier
    resolution = setup.scenario.torque_resolution_nm
    for k in range(sig.shape[1]):
        torque[k] = _via_dbc("TORQUE", "T_S", sensed_torque(plant.torque, sig[SIG_NOISE, k], resolution))
        u = 0.0 if ctrl is None else _step(ctrl, sig, k, torque[k],
                                           _via_dbc("ACT_FB", "THETA_A", plant.x[X_THETA_A]),
                                           _via_dbc("ACT_FB", "OMEGA_A", plant.x[X_OMEGA_A]))
        plant.advance(u_applied, _via_dbc("ACT_CMD", "THETA_A_REF", sig[SIG_THETA_REF, k]),
                      _via_dbc("ACT_CMD", "OMEGA_A_REF", sig[SIG_OMEGA_REF, k]), sig[SIG_T_DIST, k], setup.dt)
        u_applied = _via_dbc("SYNC", "U_D", u)
    return torque


# The offline engine, unquantized, differs from the bus by what the DBC's steps do to the loop:
# U_d in 20 uV steps (+-7 mN.m at the reducer output per half step), T_S in 0.1 mN.m steps fed
# back, theta_ref in 10 urad steps (+-5 mN.m through K_s = 1000 N.m/rad). The bound, 10 mN.m,
# is one theta_ref step of shaft torque; measured: closed loop 0.65 mN.m max (0.16 rms) on a
# 100 N.m sine. These runs turn the torque sensor's noise and step off: a DBC step that tips the
# sensor's 15.3 mN.m rounding is fed back, and the super-twisting law's sqrt|s| (unbounded gain
# at s = 0) carries it into another realisation of the loop (1 s of rated-sine-1hz, STSMC: max
# 0.77 N.m apart, IAE 0.126 on the bus, 0.146 offline); the bus with the sensor on is the next
# test's.
SENSOR_OFF = {"torque_sensor": {"noise_std_nm": 0.0, "resolution_nm": 0.0}}


@pytest.mark.parametrize("scenario, controller, enable, config, options", [
    ("rated-sine-1hz", "stsmc", 1, {}, ControlOptions()),
    ("rated-extra-1hz", None, 0, {"plant": {"limits": False, "disturbance": True}}, ControlOptions()),
    ("rated-sine-5hz", "stsmc", 1, {}, ControlOptions("motion", "eso", 50.0)),
    ("rated-sine-10hz", "pid", 1, {}, ControlOptions("motion")),
    ("rated-sine-5hz", "pid", 1, {}, ControlOptions(observer="eso")),
    ("rated-sine-10hz", "pid", 1, {}, ControlOptions("motion", "eso", 30.0)),
    ("rated-sine-5hz", "stsmc", 1, {}, ControlOptions("motion")),
    ("rated-sine-5hz", "stsmc", 1, {}, ControlOptions(observer="eso")),
    ("rated-sine-1hz", "pid", 1, {}, ControlOptions()),
])
def test_lock_step_over_the_bus_reproduces_the_offline_engine(hub, tmp_path, scenario, controller,
                                                             enable, config, options):
    setup = SimSetup(get_scenario(scenario).with_(duration_s=1.0), PARAMS, options=options)
    process = _emulator(hub, tmp_path, {"mode": "lock-step", **SENSOR_OFF, **config})
    try:
        with open_bus({"interface": "unix", "channel": hub}) as bus:
            over_bus = drive_lock_step(bus, setup, controller, enable)
    finally:
        status, _, err = stop_process(process)
    assert status == 0, err
    # The timing contract, exactly: the same loop offline, with the bus's rounding, is equal; so
    # is the compiled engine with the bus's steps on (SimSetup.through_the_bus).
    assert np.max(np.abs(over_bus - offline_through_the_dbc(setup, controller))) <= 1e-9
    gains = None if controller is None else load_gain_file(default_gain_path(f"{controller}_gwo", nominal=True)).gains
    assert np.max(np.abs(over_bus - simulate_fast(setup.through_the_bus(), controller, gains).torque)) <= 1e-9
    offline = simulate_reference(setup, controller, gains).torque
    deviation = np.max(np.abs(over_bus - offline))
    print(f"{scenario}: max |T_bus - T_offline| = {deviation * 1e3:.3g} mN.m")
    # The bus's rounding alone, against the unrounded engine: 10 mN.m, but where the STSMC runs
    # with the adapting feed-forward (motion + eso): kappa integrates the rounding's effect on the
    # observer's d_hat while its excitation rises in the fade-in, and the STSMC's sqrt|s| keeps
    # the difference (measured on the merged issue-19 tree: 251 mN.m on the 5 Hz sine with the
    # nominal file, 2.3 mN.m with the robust one; the PID 0.5 mN.m; docs/model.md section 13)
    adapting = controller == "stsmc" and options.motion != 0 and options.observer == "eso"
    bound = 0.5 if adapting else 0.01
    assert deviation <= bound, f"max |T_bus - T_offline| = {deviation:.3g} N.m"
    assert np.max(np.abs(offline)) > 10.0           # the comparison is not between zeros
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["syncs_answered"] == len(offline) and summary["frames"]["dropped"] == 0


def _iae(torque: np.ndarray, t_ref: np.ndarray, dt: float = DT) -> float:
    e = np.abs(t_ref - torque)
    return float(0.5 * (e[1:] + e[:-1]).sum() * dt)


# iae_rel: how close the offline engine with the same sensor (no DBC rounding) comes to the
# bus's IAE; measured -0.014 % (PID 10 Hz) and -0.022 % (PID 5 Hz). None for the STSMC: there
# the realisation differs (the comment above SENSOR_OFF): the exact contract is the check.
@pytest.mark.parametrize("scenario, controller, options, iae_rel", [
    ("rated-sine-1hz", "stsmc", ControlOptions(), None),
    ("rated-sine-10hz", "pid", ControlOptions("motion", "eso", 30.0), 1e-3),
    ("rated-sine-5hz", "pid", ControlOptions(observer="eso"), 1e-3),
])
def test_lock_step_with_the_shipped_torque_sensor_is_the_offline_engine_with_the_same_sensor(
        hub, tmp_path, scenario, controller, options, iae_rel):
    """The emulator's default sensor (noise, seed, step: load_config().sensor_fields) in the
    offline engine: the same seeded noise at every sample and the same rounding, so the bus's
    trace is the engine's to the last bit once the engine rounds what crosses the bus."""
    sensor = load_config().sensor_fields
    assert sensor["torque_noise_nm"] > 0.0 and sensor["torque_resolution_nm"] > 0.0   # on by default
    setup = SimSetup(get_scenario(scenario).with_(duration_s=1.0, **sensor), PARAMS, options=options)
    process = _emulator(hub, tmp_path, {"mode": "lock-step"})
    try:
        with open_bus({"interface": "unix", "channel": hub}) as bus:
            over_bus = drive_lock_step(bus, setup, controller, enable=1)
    finally:
        status, _, err = stop_process(process)
    assert status == 0, err
    assert np.max(np.abs(over_bus - offline_through_the_dbc(setup, controller))) <= 1e-9
    gains = load_gain_file(default_gain_path(f"{controller}_gwo", nominal=True)).gains
    assert np.max(np.abs(over_bus - simulate_fast(setup.through_the_bus(), controller, gains).torque)) <= 1e-9
    step = sensor["torque_resolution_nm"]
    assert np.max(np.abs(over_bus / step - np.round(over_bus / step))) < 1e-6      # on its grid
    clean = simulate_reference(dataclasses.replace(setup, scenario=get_scenario(scenario).with_(duration_s=1.0)),
                               controller, gains).torque
    assert np.std(over_bus - clean) > 0.5 * sensor["torque_noise_nm"]             # the noise is in
    if iae_rel is not None:
        t_ref = setup.signals()[SIG_T_REF]
        bus, engine = _iae(over_bus, t_ref), _iae(simulate_reference(setup, controller, gains).torque, t_ref)
        print(f"{scenario} {controller}: IAE bus {bus:.5f}, offline with the sensor {engine:.5f} N.m.s")
        assert bus == pytest.approx(engine, rel=iae_rel)


def test_real_time_mode_answers_syncs_trips_its_watchdog_and_writes_the_summary_on_sigterm(hub, tmp_path):
    # A watchdog long enough that this test process being descheduled on a busy machine does
    # not trip it while SYNCs still run.
    process = _emulator(hub, tmp_path, {"mode": "real-time", "drive": {"watchdog_timeout_s": 0.2}})
    try:
        with open_bus({"interface": "unix", "channel": hub}) as bus:
            d, rx = Daemon(), Receiver()
            bus.send(d.heartbeat())
            for k in range(100):
                bus.send(d.act(k))
                bus.send(d.sync(k, 0.05))
                status = _await_answers(bus, rx, k)["DRIVE_STATUS"]
                time.sleep(0.001)
            assert status["STATE"] == STATE.ENABLED, status
            time.sleep(0.3)                          # SYNC stops: the watchdog trips
            bus.send(d.sync(100, 0.05))
            status = _await_answers(bus, rx, 100)["DRIVE_STATUS"]
            assert status["STATE"] == STATE.FAULT and status["FAULT_WATCHDOG"] == 1, status
    finally:
        code, _, err = stop_process(process)
    assert code == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["syncs_answered"] == 101 and summary["drive"]["trips"]["fault_watchdog"] == 1
    assert summary["simulated_s"] > 0.4 and summary["physics"]["cost_fraction_of_real_time"] < 0.1


# -- configuration ---------------------------------------------------------------------------------

def test_the_shipped_configuration_loads_and_an_empty_file_means_it(tmp_path):
    (tmp_path / "empty.yaml").write_text("")
    shipped, empty = load_config(), load_config(tmp_path / "empty.yaml")
    assert dataclasses.replace(empty, source=shipped.source) == shipped
    assert shipped.bus == {"interface": "unix", "channel": "@els"} and shipped.mode == "real-time"
    assert shipped.substeps_per_period == 10


def test_a_parameter_file_is_relative_to_the_configuration_file(tmp_path):
    (tmp_path / "p.yaml").write_text(Path(PARAMS_PATH).read_text())
    (tmp_path / "c.yaml").write_text("plant: {params: p.yaml}\n")
    assert load_config(tmp_path / "c.yaml").params_path == tmp_path / "p.yaml"


PARAMS_PATH = str(Path(DEFAULT_PATH).with_name("els_params.yaml"))


@pytest.mark.parametrize("doc, field", [
    ({"bogus": 1}, "field bogus: unknown key"),
    ({"drive": {"watchdog": 0.01}}, "field drive.watchdog: unknown key"),
    ({"actuator": {"profile": {"type": "sine", "phase": 1}}}, "field actuator.profile.phase: unknown key"),
    ({"bus": "can0"}, "field bus: must be a mapping"),
    ({"period_s": "1ms"}, "field period_s: must be a number"),
    ({"plant": {"limits": 1}}, "field plant.limits: must be true or false"),
    ({"torque_sensor": {"noise_seed": 1.5}}, "field torque_sensor.noise_seed: must be a whole number"),
    ({"bus": {"interface": "socketcann"}}, "field bus.interface: must be one of"),
    ({"mode": "fast"}, "field mode: must be one of"),
    ({"period_s": 0.1}, "field period_s: must be in"),
    ({"drive": {"watchdog_timeout_s": 0.0}}, "field drive.watchdog_timeout_s: must be in"),
    ({"drive": {"max_cycle_gap": 16}}, "field drive.max_cycle_gap: must be in"),
    ({"drive": {"watchdog_timeout_s": 0.0005}}, "field drive.watchdog_timeout_s: must be longer than"),
    ({"torque_sensor": {"noise_std_nm": -1.0}}, "field torque_sensor.noise_std_nm: must be in"),
    ({"substep_s": 0.00015}, "field substep_s: period_s = 0.001 s must be a whole number"),
    ({"duration_s": float("nan")}, "field duration_s: must be finite"),
    ({"plant": {"params": "missing.yaml"}}, "field plant.params:"),
    ({"realtime": {"time_scale": 0.5}}, "field realtime.time_scale: must be in"),
    ({"mode": "lock-step", "realtime": {"time_scale": 5.0}}, "field realtime.time_scale: slow motion"),
])
def test_a_bad_configuration_is_refused_naming_file_and_field(tmp_path, doc, field):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ") and field in str(info.value)


def test_an_unreadable_configuration_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=f"{tmp_path / 'nope.yaml'}: cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_a_bad_option_exits_2_with_one_line():
    result = subprocess.run([*map(str, EMULATOR), "--mode", "fast"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "argument --mode: invalid choice: 'fast'" in result.stderr


@pytest.mark.parametrize("content, expected", [
    (None, "nope.yaml: cannot read configuration file"),
    ("drive: {watchdog_timeout_s: fast}\n", "field drive.watchdog_timeout_s: must be a number"),
    ("torque_sensor: {resolution_nm: 100}\n", "field torque_sensor.resolution_nm: must be in"),
    ("torque_sensor: {resolution_nm: 0.00001}\n", "field torque_sensor.resolution_nm: 1e-05 N.m is finer than the bus"),
])
def test_the_command_exits_2_with_one_line_naming_the_file_and_field(tmp_path, content, expected):
    path = tmp_path / ("nope.yaml" if content is None else "bad.yaml")
    if content is not None:
        path.write_text(content)
    result = subprocess.run([*map(str, EMULATOR), "--config", str(path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and expected in lines[0]


def test_help_lists_every_option():
    result = subprocess.run([*map(str, EMULATOR), "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0
    for option in ("--config", "--mode", "--bus-interface", "--bus-channel", "--summary", "--duration"):
        assert option in result.stdout


def test_the_nodes_accept_the_frames_they_listen_to_and_no_others():
    """The bench's nodes take what the DBC names them receivers of (the daemon's frames and
    every e-stop) and the frames they send themselves (one from the bus is a foreign sender's,
    counted: plant_emulator/node.py), no foreign identifier."""
    from elsd.protocol import default_protocol
    from plant_emulator.node import acceptance_filters
    protocol = default_protocol()
    accepted = {f["can_id"] for f in acceptance_filters(protocol)}
    names = {protocol.by_id[i].name for i in accepted}
    assert names == {"SYNC", "ACT_CMD", "HEARTBEAT", "ESTOP_ELSD", "ESTOP_LOAD_DRIVE",
                     "ESTOP_TORQUE_SENSOR", "ESTOP_ACTUATOR", "TORQUE", "DRIVE_STATUS", "ACT_FB"}
    bus = can.Bus(interface="virtual", channel=f"filters-{os.getpid()}",
                  can_filters=acceptance_filters(protocol))
    sender = can.Bus(interface="virtual", channel=f"filters-{os.getpid()}")
    try:
        for frame_id in (0x7FF, protocol.by_name["TORQUE"].frame_id, protocol.by_name["SYNC"].frame_id):
            sender.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=b"\0" * 4))
        got = [bus.recv(0.1) for _ in range(3)]
        assert [m.arbitration_id if m else None for m in got] == [protocol.by_name["TORQUE"].frame_id,
                                                                  protocol.by_name["SYNC"].frame_id, None]
    finally:
        bus.shutdown()
        sender.shutdown()

"""The daemon and the emulator with a CiA 402 loading drive, as processes on one bus: the faults
only a CANopen drive has (its EMCY, its heartbeat lost, its statusword falling out of Operation
enabled, an NMT stop from elsewhere on the bus) and the drives the daemon must refuse at its
SDO start-up (another device profile, no cyclic synchronous torque, a fixed PDO map of its own)
or before the bus opens (an EDS missing an object).

The faults that both drive protocols share (killed processes, e-stops, bad frames) are the
parametrized tests of test_integration.py. Each fault here must end the run in FAULT with the
drive's torque command zero and the drive not enabled, and the reason in the summary; the
emulator runs in lock-step, so a fault injected at an instant of plant time lands in RUNNING
however long the processes take to start (the TCG guest: about a minute).
"""
from __future__ import annotations

import subprocess

import can
import pytest

from elsd.daemon.demo import python_module
from elsd.protocol import cia402
from tests.support.eds_variants import device_type_0x20191, eds_variant, other_tpdo1_map, without_cst
from tests.support.rig import NODE_ID, PROFILE, Rig, rpdos_after

pytestmark = pytest.mark.slow

INJECT_AT_S = 0.6       # plant time of an injected fault: RUNNING by then (ARMED takes ~0.1 s)


def faulted_run(tmp_path, bus, faults: dict | None = None, during=None) -> tuple[dict, list]:
    """One autostarted lock-step run of PROFILE for 3 s with the emulator's `faults` injected (or
    `during(rig)` done while RUNNING); the daemon's summary and the frames on the bus. The run
    must end in FAULT (exit 1)."""
    with Rig(tmp_path, bus, emulator={"mode": "lock-step", "faults": faults or {}},
             drive="cia402") as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", "3")
        if during is not None:
            rig.wait_state("RUNNING", timeout_s=30 * bus.time_scale)
            during(rig)
        status = rig.wait_exit(60 * bus.time_scale)
        summary = rig.summary()
        frames = list(rig.sniffer.frames)
    assert status == 1, summary.get("fault")
    return summary, frames


def assert_drive_switched_off(summary: dict, frames: list) -> None:
    """FAULT, then every RPDO zero torque and no enable operation."""
    assert summary["state"] == "FAULT"
    fault = next(t for t in summary["transitions"] if t["to"] == "FAULT")
    commands = rpdos_after(frames, fault["cycle"])
    assert commands, "the fault's RPDOs"
    controlword, torque = commands[-1]
    assert torque == 0.0 and controlword != cia402.CW_ENABLE_OPERATION, commands[-3:]
    magnitudes = [abs(t) for _, t in commands]
    assert magnitudes == sorted(magnitudes, reverse=True), "ramped down, never up"


def test_the_drives_emcy_faults_the_daemon_with_its_code(tmp_path, bus_under_test):
    summary, frames = faulted_run(tmp_path, bus_under_test,
                                     {"emcy_at_s": {"time": INJECT_AT_S, "code": 0x2310}})
    assert summary["fault"]["kind"] == "DRIVE_FAULT", summary["fault"]
    assert "0x2310" in summary["fault"]["reason"], summary["fault"]
    assert_drive_switched_off(summary, frames)
    emcy_id = cia402.EMCY_BASE + NODE_ID
    assert any(m.arbitration_id == emcy_id and cia402.decode_emcy(bytes(m.data)).code == 0x2310
               for m in frames)


def test_the_drives_heartbeat_lost_faults_the_daemon(tmp_path, bus_under_test):
    summary, frames = faulted_run(tmp_path, bus_under_test, {"heartbeat_stop_s": INJECT_AT_S})
    assert summary["fault"]["kind"] == "DRIVE_FAULT", summary["fault"]
    assert "heartbeat lost" in summary["fault"]["reason"], summary["fault"]
    assert_drive_switched_off(summary, frames)


def test_a_statusword_falling_out_of_operation_enabled_faults_the_daemon(tmp_path, bus_under_test):
    summary, frames = faulted_run(tmp_path, bus_under_test, {"leave_operation_at_s": INJECT_AT_S})
    assert summary["fault"]["kind"] == "DRIVE_FAULT", summary["fault"]
    assert "left Operation enabled" in summary["fault"]["reason"], summary["fault"]
    assert_drive_switched_off(summary, frames)


def test_an_nmt_stop_from_the_bus_faults_the_daemon(tmp_path, bus_under_test):
    """Another master (a tool left on the bus) stops the drive: no more TPDOs, its heartbeat
    says STOPPED; the daemon faults on whichever it sees first."""
    def nmt_stop(rig):
        rig.send(can.Message(arbitration_id=0x000, is_extended_id=False, data=bytes([0x02, NODE_ID])))

    summary, frames = faulted_run(tmp_path, bus_under_test, during=nmt_stop)
    assert summary["fault"]["kind"] in ("DRIVE_FAULT", "TORQUE_TIMEOUT"), summary["fault"]
    reason = summary["fault"]["reason"]
    assert "NMT" in reason or "TPDO1 missing" in reason, summary["fault"]
    assert_drive_switched_off(summary, frames)


# --- refused at start-up ------------------------------------------------------------------
def refused_start(tmp_path, bus, daemon_drive: dict | None = None, emulator_eds=None) -> tuple[int, str, list]:
    """The daemon started against the emulator (its drive described by `emulator_eds`, the
    shipped EDS if None); exit status, stderr and every frame on the bus."""
    emulator = {"mode": "lock-step"}
    if emulator_eds is not None:
        emulator["drive"] = {"eds": str(emulator_eds)}
    with Rig(tmp_path, bus, emulator=emulator, drive="cia402",
             daemon={"drive": daemon_drive or {}}) as rig:
        config = rig.write_daemon_config()
        rig.wait_bench()        # the emulator's drive up, as a bench's is before `elsd run`
        result = subprocess.run(python_module("elsd.cli", "run", "--config", str(config),
                                              "--out", str(rig.out)),
                                capture_output=True, text=True, timeout=120 * bus.time_scale)
        frames = list(rig.sniffer.frames)
    return result.returncode, result.stderr, frames


NMT_START = bytes([0x01, NODE_ID])


def error_lines(stderr: str) -> list[str]:
    """The error lines of elsd run's stderr (its log lines, "elsd: ...", go there too)."""
    return [line for line in stderr.splitlines() if not line.startswith("elsd: ")]


def sent_by_the_daemon(frames: list) -> list:
    """Frames the daemon sent: everything but the emulated drive's own (its boot-up, heartbeats
    and SDO answers, 0x580 + id)."""
    drive_ids = {0x580 + NODE_ID, cia402.HEARTBEAT_BASE + NODE_ID}
    return [m for m in frames if m.arbitration_id not in drive_ids]


@pytest.mark.parametrize("variant, message", [
    (device_type_0x20191, "0x1000"),
    (without_cst, "cyclic synchronous torque"),
    (other_tpdo1_map, "0x1A00"),
])
def test_a_drive_the_daemon_cannot_run_is_refused_at_its_sdo_start_up(tmp_path, bus_under_test,
                                                                         variant, message):
    status, err, frames = refused_start(tmp_path, bus_under_test, emulator_eds=variant(tmp_path))
    lines = error_lines(err)
    assert status == 2 and len(lines) == 1 and message in lines[0], err
    assert f"node {NODE_ID}" in lines[0]
    sent = sent_by_the_daemon(frames)
    assert any(0x600 + NODE_ID == m.arbitration_id for m in sent), "it asked over SDO"
    assert not any(m.arbitration_id == 0 and bytes(m.data) == NMT_START for m in sent), "never started"
    assert not any(m.arbitration_id == cia402.SYNC_COB_ID for m in sent), "no SYNC"
    assert not (tmp_path / "run").exists(), "no run folder is left"


def test_an_eds_missing_an_object_is_refused_before_the_bus_opens(tmp_path, bus_under_test):
    eds = eds_variant(tmp_path, "no_target_torque.eds", remove=("6071",))
    status, err, frames = refused_start(tmp_path, bus_under_test, daemon_drive={"eds": str(eds)})
    lines = error_lines(err)
    assert status == 2 and len(lines) == 1 and "0x6071" in lines[0], err
    assert sent_by_the_daemon(frames) == [], "nothing sent on the bus"


def test_a_torque_command_beyond_the_motors_continuous_rating_faults_the_daemon_on_its_i2t(
        tmp_path, bus_under_test):
    """The daemon's I2t monitor on the torque target it sends (T_cmd, N*m): a motor rated 5 N.m
    of a 0.5 s time constant in the daemon's parameter file (ratings outside the digest: the
    shipped torque-drive gains run unchanged) on the rated 1 Hz sine faults MOTOR_OVERLOAD; the
    last RPDO zero torque without enable operation, the reason with its figures."""
    import yaml

    from plant_emulator.params import DEFAULT_PATH
    doc = yaml.safe_load(DEFAULT_PATH.read_text())
    doc["loading_motor"]["T_m_nominal"]["value"] = 5.0
    doc["loading_motor"]["thermal_tau_s"]["value"] = 0.5
    params = tmp_path / "daemon_params.yaml"
    params.write_text(yaml.safe_dump(doc))
    bus = bus_under_test
    with Rig(tmp_path, bus, emulator={"mode": "lock-step"}, drive="cia402") as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", "3",
                         config={"plant_params": str(params)})
        status = rig.wait_exit(60 * bus.time_scale)
        summary = rig.summary()
        frames = list(rig.sniffer.frames)
    assert status == 1, summary.get("fault")
    assert summary["fault"]["kind"] == "MOTOR_OVERLOAD", summary["fault"]
    assert "(I2t)" in summary["fault"]["reason"] and "limit_nm = 5" in summary["fault"]["reason"]
    assert summary["drive"]["command_quantity"] == "motor_torque"
    assert summary["drive"]["motor_torque_rms_limit_nm"] == 5.0
    fault = next(t for t in summary["transitions"] if t["to"] == "FAULT")
    commands = rpdos_after(frames, fault["cycle"])
    assert commands, "the fault's RPDOs"
    controlword, torque = commands[-1]
    assert torque == 0.0 and controlword != cia402.CW_ENABLE_OPERATION, commands[-3:]

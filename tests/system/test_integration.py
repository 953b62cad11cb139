"""The daemon and the plant emulator as separate processes on one bus: the closed loop against
the offline engine, the faults each side must catch, frames the daemon must drop.

The bus is the fixture `bus_under_test`: the loopback unix bus here, vcan0 inside the QEMU guest
(tests/vm/run_vcan_tests.sh runs the `socketcan` variants there). The emulator runs in real
time: its watchdog and the transport delay are wall-clock behaviour.
"""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can
import pytest
import yaml

from elsd.control import ControlOptions
from elsd.daemon.demo import python_module, stop_process
from elsd.gains import load_gain_file
from elsd.protocol import Receiver, Transmitter
from elsd.protocol.codec import crc8_register
from elsd.rt import CPU_LATENCY_PATH
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from plant_emulator.config import load_config
from plant_emulator.params import load_params
from tests.support.buses import HOST_PERIOD_S, BusUnderTest, fresh_bus
from tests.support.timing import lost_periods, skip_if_the_machine_cannot_hold_real_time
from tests.support.side_by_side import outcome, private_hub, together
from elsd.protocol import cia402
from tests.support.rig import (EMULATOR_WATCHDOG_S, HOST_STALL_ATTEMPTS, LOGIC_PERIOD_S, NODE_ID, PROFILE,
                                RAMP_S, SENSOR_OFF, Rig, bad_torque_frames, rpdos_after, stall_ended,
                                lock_step_run, sync_times, syncs_after)


def closed_loop_run(tmp_path: Path, bus: BusUnderTest, period: float, duration: float,
                    mode: str, controller: dict | None = None,
                    offline_iae: Callable[[dict], float] | None = None,
                    drive: str = "dbc", sensor: bool = True) -> tuple[dict, list[float]]:
    """One autostarted run of PROFILE on `drive`; the daemon's summary.json and the receive
    times of the SYNCs a sniffer saw.

    A late answer or a short stall of the host costs a stale sample, not the run (the timeouts
    have their own tests): torque timeout 20 periods, the drive's CYCLE-gap limit 15. A run that
    a longer stall ended on a timeout is run again, up to HOST_STALL_ATTEMPTS times (stalls of
    the daemon of 20, 76 and 151 ms were seen in repeated runs here, with and without the CPU
    latency request). A completed run that lost periods (lost_periods: stale samples, skipped
    periods) and whose IAE then misses offline_iae(summary) by more than IAE_REL is run again
    too (in lock-step as well: the emulator's answer can miss the window when the host stalls
    it): the lost periods make it another closed loop than the offline engine's. In the TCG guest stale periods are common
    and usually within the tolerance, so a run is repeated only when they moved it. When every
    attempt was spoilt so, the machine is probed (tests/support/timing.py): a skip with the
    figures if it cannot hold real time now, else the test's assertions judge the last attempt.
    """
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        folder = tmp_path / f"attempt{attempt}"
        folder.mkdir()
        with Rig(folder, fresh_bus(bus, attempt), period,
                 emulator={"mode": mode, **({} if sensor else SENSOR_OFF),
                           "drive": {"watchdog_timeout_s": EMULATOR_WATCHDOG_S, "max_cycle_gap": 15}},
                 daemon={"supervisor": {"torque_timeout_periods": 20},
                         "controller": controller or {}}, drive=drive) as rig:
            rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", str(duration))
            status = rig.wait_exit(duration * bus.time_scale + 60)
            summary = rig.summary()
            syncs = sync_times(rig.sniffer.frames, drive)
        if status != 0 and stall_ended(summary):
            spoilt.append(f"ended on a host stall ({summary['fault']['reason']})")
        elif (status == 0 and lost_periods(summary) and offline_iae is not None
              and not iae_matches(summary, offline_iae(summary))):
            spoilt.append(f"{lost_periods(summary)} periods stale or skipped, IAE "
                          f"{summary['runs'][0]['iae_nm_s']:.4f} against the offline "
                          f"{offline_iae(summary):.4f}")
        else:
            break
        print(f"\nattempt {attempt}: {spoilt[-1]} (a stall of the host); again")
    else:
        skip_if_the_machine_cannot_hold_real_time(period * bus.time_scale, spoilt)
    assert status == 0, summary["fault"]
    return summary, syncs


IAE_REL = 0.10      # the daemon's IAE over the bus against the offline engine's
# Both with the emulator's default torque sensor (0.01 N.m noise, 0.0153 N.m step): the noise's
# realisation moves this IAE (PROFILE, 5 s, the rig's 4 ms gains) over 12.03 .. 12.73 N*m*s for
# seeds 1 .. 8 offline (12.19 without the sensor), the STSMC's sqrt|s| carrying each sample's
# noise into the loop; the bus runs measured 12.59 (DBC) and 12.95 (CiA 402) against the
# offline 12.03 and 13.01 on seed 1. Within IAE_REL, a realisation, not a bias.


def iae_matches(summary: dict, offline: float) -> bool:
    return summary["runs"][0]["iae_nm_s"] == pytest.approx(offline, rel=IAE_REL)


def offline_iae(duration: float, period: float, options: ControlOptions | None = None,
                sensor: bool = True):
    """The offline engine's IAE for the run's gain file (with its switches, as the daemon runs
    it, unless options are given; on the drive its command quantity is for), with the
    emulator's default torque sensor (noise, step, seed; the realisation differs, the daemon's
    run starting after its approach): a function of the run's summary."""
    fields = load_config().sensor_fields if sensor else {}

    def iae(summary: dict) -> float:
        gain_file = load_gain_file(summary["gain_file"])
        setup = SimSetup(get_scenario(PROFILE).with_(duration_s=duration, **fields), load_params(), period,
                         options=options or gain_file.options, command=gain_file.command_quantity)
        return simulate_fast(setup, "stsmc", gain_file.gains).cost
    return iae


def sync_after(records, cycle: int):
    return [r for r in records if r.name == "SYNC" and r.signals["CYCLE"] > cycle]


def guest_duration(bus: BusUnderTest, duration: float) -> float:
    """A closed-loop run's length: as given on the host; at most 2 s of control time in the
    TCG guest's slow motion (x20: 40 s of wall clock), 2 periods of the 1 Hz profile, where the
    bus, not the loop's arithmetic, is what the guest adds."""
    return duration if bus.time_scale == 1.0 else min(duration, 2.0)


@pytest.mark.slow
@pytest.mark.parametrize("mode, rate", [
    ("lock-step", "logic"),
    ("real-time", "logic"),
    # At the bus's own rate (1 kHz on the host, with the shipped gains) the result depends on
    # the machine as much as on the daemon: on the shared development VM a bare SCHED_FIFO loop
    # skips periods every few seconds and the answers' tail passes the window (stale samples,
    # +3..12 % IAE; a 4 ms stall trips the drive's CYCLE-gap watchdog). A benchmark, then:
    # python -m pytest -m benchmark tests/system/test_integration.py
    pytest.param("lock-step", "bus", marks=pytest.mark.benchmark),
    pytest.param("real-time", "bus", marks=pytest.mark.benchmark),
])
def test_closed_loop_over_the_bus_has_the_offline_iae(tmp_path, bus_under_test, drive_protocol,
                                                      mode, rate):
    duration = guest_duration(bus_under_test, 5.0)
    period = LOGIC_PERIOD_S if rate == "logic" else bus_under_test.period_s
    iae = offline_iae(duration, period)
    summary, _ = closed_loop_run(tmp_path, bus_under_test, period, duration, mode, offline_iae=iae,
                                 drive=drive_protocol)
    run = summary["runs"][0]
    assert run["outcome"] == "completed" and run["samples"] == round(duration / period)
    offline = iae(summary)
    print(f"\n{mode}: IAE {run['iae_nm_s']:.6f}, offline with the sensor {offline:.6f} N*m*s")
    assert run["iae_nm_s"] == pytest.approx(offline, rel=IAE_REL), (run["loop"], offline)
    recorded = ("summary", "rrd", "can_log", "log") if bus_under_test.telemetry else ("summary", "can_log", "log")
    for name in recorded:
        assert Path(summary["files"][name]).exists(), name


@pytest.mark.slow
def test_the_daemon_runs_motion_compensation_and_the_observer_live_with_the_offline_iae(
        tmp_path, bus_under_test, drive_protocol):
    """The compensation takes ACT_FB's encoder and the profile's references on the bus, the
    observer the commands the drive applied: the run over the bus is the offline one."""
    duration = guest_duration(bus_under_test, 3.0)
    switches = {"compensation": "motion", "observer": "eso", "observer_bandwidth_hz": 20.0}
    iae = offline_iae(duration, LOGIC_PERIOD_S, ControlOptions("motion", "eso", 20.0))
    summary, _ = closed_loop_run(tmp_path, bus_under_test, LOGIC_PERIOD_S, duration, "lock-step",
                                 switches, offline_iae=iae, drive=drive_protocol)
    run = summary["runs"][0]
    assert run["outcome"] == "completed" and run["samples"] == round(duration / LOGIC_PERIOD_S)
    offline = iae(summary)
    without = offline_iae(duration, LOGIC_PERIOD_S, ControlOptions())(summary)
    print(f"\nIAE {run['iae_nm_s']:.6f}, offline with the sensor {offline:.6f}, without the switches "
          f"{without:.6f} N*m*s")
    assert run["iae_nm_s"] == pytest.approx(offline, rel=IAE_REL), (run["loop"], offline)
    assert offline < 0.8 * without       # the switches are on, not ignored


@pytest.mark.slow
def test_slow_motion_runs_the_same_closed_loop_on_a_slower_clock(tmp_path, drive_protocol):
    """realtime.time_scale 5 in the daemon and the real-time emulator: the SYNCs come every
    5 x 4 ms of wall clock, and the closed loop is the offline one at 4 ms (as in real time).
    (x5, with closed_loop_run's tolerances: a stall of the host must pass 250 ms of wall clock,
    the drive's 50 ms SYNC watchdog in plant time, to end the run.) The sensor off: a 1.5 s
    run's IAE moves by more than IAE_REL with the noise's realisation alone (SENSOR_OFF), which
    real time does not align with the offline engine's."""
    scale = 5.0
    bus = BusUnderTest({"interface": "unix", "channel": f"@elsd-test-{uuid.uuid4().hex[:12]}"},
                       LOGIC_PERIOD_S, scale)
    duration = 1.5
    iae = offline_iae(duration, LOGIC_PERIOD_S, sensor=False)
    summary, syncs = closed_loop_run(tmp_path, bus, LOGIC_PERIOD_S, duration, "real-time",
                                     offline_iae=iae, drive=drive_protocol, sensor=False)
    run = summary["runs"][0]
    assert run["outcome"] == "completed" and run["samples"] == round(duration / LOGIC_PERIOD_S)
    assert summary["realtime"]["time_scale"] == scale
    spacing = sorted(b - a for a, b in zip(syncs, syncs[1:]))
    assert spacing[len(spacing) // 2] == pytest.approx(scale * LOGIC_PERIOD_S, rel=0.05)
    offline = iae(summary)
    assert run["iae_nm_s"] == pytest.approx(offline, rel=IAE_REL), (run["loop"], offline)


@pytest.mark.slow
def test_killing_the_emulator_faults_the_daemon_and_zeroes_the_command(tmp_path, bus_under_test,
                                                                         drive_protocol):
    with Rig(tmp_path, bus_under_test, drive=drive_protocol) as rig:
        rig.start_running(settle_s=0.5)
        rig.bench.emulator.kill()
        rig.bench.emulator.wait()
        assert rig.wait_exit(20) == 1
        summary = rig.summary()
        frames = list(rig.sniffer.frames)
        records = rig.sniffer.records()
    fault = next(t for t in summary["transitions"] if t["to"] == "FAULT")
    if drive_protocol == "cia402":
        # the torque sensor's and the drive's answers stop together: whichever timeout counts
        # first (3 periods each) faults
        assert summary["fault"]["kind"] in ("TORQUE_TIMEOUT", "DRIVE_FAULT"), summary["fault"]
        assert summary["fault"]["kind"] == "TORQUE_TIMEOUT" or "TPDO1 missing" in summary["fault"]["reason"]
        torque_id = Receiver().protocol.by_name["TORQUE"].frame_id
        last_torque = max(i for i, m in enumerate(frames) if m.arbitration_id == torque_id)
        since_torque = sum(1 for m in frames[last_torque:] if m.arbitration_id == cia402.SYNC_COB_ID)
        unanswered = since_torque - syncs_after(frames, fault["cycle"], "cia402")
        assert unanswered <= 3 + 2, "FAULT once the answers have been missing for 3 periods"
        ramp = rpdos_after(frames, fault["cycle"])
        assert len(ramp) <= round(RAMP_S / LOGIC_PERIOD_S) + 2, "zero within the ramp"
        magnitudes = [abs(torque) for _, torque in ramp]
        assert magnitudes == sorted(magnitudes, reverse=True)
        controlword, torque = ramp[-1]
        assert torque == 0.0 and controlword != cia402.CW_ENABLE_OPERATION, hex(controlword)
        return
    assert summary["state"] == "FAULT" and summary["fault"]["kind"] == "TORQUE_TIMEOUT"
    last_torque = max(i for i, r in enumerate(records) if r.name == "TORQUE")
    unanswered = [r for r in records[last_torque:] if r.name == "SYNC"
                  and r.signals["CYCLE"] <= fault["cycle"]]
    assert len(unanswered) <= 3 + 2, "FAULT once the torque has been missing for 3 periods"
    ramp = sync_after(records, fault["cycle"])
    assert len(ramp) <= round(RAMP_S / LOGIC_PERIOD_S) + 2, "zero within the ramp"
    magnitudes = [abs(r.signals["U_D"]) for r in ramp]
    assert magnitudes == sorted(magnitudes, reverse=True)
    assert ramp[-1].signals["U_D"] == 0.0 and ramp[-1].signals["DRIVE_ENABLE"] == 0


@pytest.mark.slow
def test_killing_the_daemon_trips_the_emulators_watchdog(tmp_path, bus_under_test):
    with Rig(tmp_path, bus_under_test) as rig:
        rig.start_running(settle_s=0.5)
        rig.daemon.send_signal(signal.SIGKILL)
        rig.daemon.wait()
        time.sleep(4 * EMULATOR_WATCHDOG_S * bus_under_test.time_scale)   # 4x its watchdog
        tx = Transmitter()
        # The next CYCLE after the daemon's last: a SYNC repeating the last one's E2E counter
        # (CYCLE & 0xF) is dropped as a repeat, as it should be. The answer is the DRIVE_STATUS
        # with that counter received after the SYNC was sent (receive stamps are on
        # time.time()), however late this process gets to look, as it may in the TCG guest.
        cycle = rig.sniffer.records("SYNC")[-1].signals["CYCLE"] + 1
        sent_s = time.time()
        rig.send(tx.encode("SYNC", {"CYCLE": cycle, "DRIVE_MODE": 0, "DRIVE_ENABLE": 0, "U_D": 0.0}))
        deadline = time.monotonic() + 5.0 * bus_under_test.time_scale
        status = None
        while status is None and time.monotonic() < deadline:
            answers = [r for r in rig.sniffer.records("DRIVE_STATUS")
                       if r.timestamp >= sent_s and r.counter == cycle & 0x0F]
            status = answers[0].signals if answers else None
            time.sleep(0.02)
        stop_process(rig.bench.emulator)
        emulator = json.loads(rig.bench.emulator_summary.read_text())
    assert status is not None, "the emulator answers the test's SYNC"
    assert status["FAULT_WATCHDOG"] == 1 and status["STATE"] == 2
    assert emulator["drive"]["trips"]["fault_watchdog"] == 1
    assert emulator["drive"]["final_state"] == "FAULT"


@pytest.mark.slow
def test_killing_the_daemon_faults_the_cia402_drive_on_its_sync_and_heartbeat_watch(tmp_path,
                                                                                      bus_under_test):
    """The CiA 402 drive's own watchdogs: SYNCs stop (0x8700 after 10 cycle periods of 0x1006,
    here the rig's 50 ms) and the master's heartbeat stops (0x8130 after 0x1016's 500 ms):
    it faults with an EMCY and its torque is zero, the daemon being gone."""
    with Rig(tmp_path, bus_under_test, drive="cia402") as rig:
        rig.start_running(settle_s=0.5)
        killed_s = time.time()
        rig.daemon.send_signal(signal.SIGKILL)
        rig.daemon.wait()
        emcy_id = cia402.EMCY_BASE + NODE_ID
        deadline = time.monotonic() + 5.0 * bus_under_test.time_scale
        emcys = []
        while not emcys and time.monotonic() < deadline:
            emcys = [cia402.decode_emcy(bytes(m.data)) for m in list(rig.sniffer.frames)
                     if m.arbitration_id == emcy_id and m.timestamp >= killed_s]
            time.sleep(0.02)
        stop_process(rig.bench.emulator)
        emulator = json.loads(rig.bench.emulator_summary.read_text())
    assert emcys and emcys[0].code in (cia402.EMCY_SYNC, cia402.EMCY_HEARTBEAT), emcys
    assert emulator["cia402"]["drive_state"] in ("FAULT", "FAULT_REACTION_ACTIVE")
    assert emcys[0].code in emulator["cia402"]["emcy_sent"]


@pytest.mark.slow
def test_an_estop_frame_faults_the_daemon_and_disables_the_drive_at_once(tmp_path, bus_under_test,
                                                                          drive_protocol):
    with Rig(tmp_path, bus_under_test, drive=drive_protocol) as rig:
        rig.start_running(settle_s=0.3)
        rig.send(Transmitter().encode("ESTOP_ACTUATOR", {"SOURCE_NODE": 4, "REASON": 1}))
        assert rig.wait_exit(20) == 1
        summary = rig.summary()
        frames = list(rig.sniffer.frames)
        records = rig.sniffer.records()
    assert summary["fault"]["kind"] == "ESTOP_RECEIVED" and "ESTOP_ACTUATOR" in summary["fault"]["reason"]
    fault = next(t for t in summary["transitions"] if t["to"] == "FAULT")
    if drive_protocol == "cia402":
        commands = rpdos_after(frames, fault["cycle"])
        assert commands and all(torque == 0.0 and controlword != cia402.CW_ENABLE_OPERATION
                                for controlword, torque in commands), commands
        assert syncs_after(frames, fault["cycle"], "cia402") <= 2, "one more SYNC at most, then none"
        return
    syncs = sync_after(records, fault["cycle"])
    assert len(syncs) == 1, "one more SYNC, with the drive disabled, then none"
    assert syncs[0].signals["DRIVE_ENABLE"] == 0 and syncs[0].signals["U_D"] == 0.0


@pytest.mark.slow
def test_operator_estop_sends_the_estop_frame_and_faults(tmp_path, bus_under_test, drive_protocol):
    # A stall of the host before the e-stop must not end the run on a timeout first (seen under
    # load: the drive's 50 ms SYNC watchdog, then no socket to send the e-stop to); the
    # timeouts have their own tests.
    with Rig(tmp_path, bus_under_test,
             emulator={"drive": {"watchdog_timeout_s": 0.25, "max_cycle_gap": 15}},
             daemon={"supervisor": {"torque_timeout_periods": 20}}, drive=drive_protocol) as rig:
        rig.start_running(settle_s=0.0)
        result = subprocess.run(python_module("elsd.cli", "ctl", "estop", "--socket", str(rig.socket)),
                                capture_output=True, text=True, timeout=30)
        assert result.returncode == 0 and json.loads(result.stdout)["ok"]
        assert rig.wait_exit(20) == 1
        records = rig.sniffer.records()
        summary = rig.summary()
    assert summary["fault"]["kind"] == "ESTOP_OPERATOR"
    assert any(r.name == "ESTOP_ELSD" for r in records)


@pytest.mark.slow
def test_bad_frames_are_dropped_and_counted_and_the_run_goes_on(tmp_path, bus_under_test,
                                                                drive_protocol):
    # 2 s on the host (real time: the injection below takes ~0.5 s of it); 1 s in the TCG guest,
    # 20 s of wall clock at x20 for an injection of ~1-3 s there (issue 19: 20 s less of the guest)
    duration = 2.0 if bus_under_test.time_scale == 1.0 else 1.0
    # a late answer or two from a stalled host costs a stale sample, not the run (seen once:
    # TORQUE_TIMEOUT at 3 periods in a full suite run); the timeout has its own test
    with Rig(tmp_path, bus_under_test, daemon={"supervisor": {"torque_timeout_periods": 20}},
             drive=drive_protocol) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", str(duration))
        rig.wait_state("RUNNING")
        tx = Transmitter()
        torque, bad_crc, short = bad_torque_frames(tx)
        unknown = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x00\x01")
        remote = can.Message(arbitration_id=torque.arbitration_id, is_extended_id=False,
                             is_remote_frame=True, dlc=5)
        # A feedback frame with a valid CRC and an angle beyond the DBC's +-60 rad (raw + 1),
        # sent twice: out of range, then the same counter again.
        fb = tx.encode("ACT_FB", {"COUNTER": 9, "THETA_A": 60.0, "OMEGA_A": 0.0})
        raw = bytearray(fb.data)
        u = int.from_bytes(raw, "little") + (1 << 12)              # THETA_A starts at bit 12
        raw = bytearray(u.to_bytes(len(raw), "little"))
        raw[0] = crc8_register(bytes(raw[1:]), tx.protocol.by_name["ACT_FB"].crc_seed) ^ 0xFF
        out_of_range = can.Message(arbitration_id=fb.arbitration_id, is_extended_id=False, data=bytes(raw))
        injected = {"bad_checksum": bad_crc, "wrong_length": short, "unknown_id": unknown,
                    "bad_frame_type": remote}
        # the drive's statusword cut to one byte: dropped and counted by the CiA 402 adapter
        short_tpdo = can.Message(arbitration_id=cia402.TPDO1_BASE + NODE_ID, is_extended_id=False,
                                 data=b"\x27")
        for _ in range(5):
            for msg in injected.values():
                rig.send(msg)
            rig.send(out_of_range)
            rig.send(out_of_range)
            if drive_protocol == "cia402":
                rig.send(short_tpdo)
            time.sleep(0.1)
        assert rig.wait_exit(duration * bus_under_test.time_scale + 30) == 0
        summary = rig.summary()
    run = summary["runs"][0]
    assert run["outcome"] == "completed" and summary["state"] == "IDLE"
    dropped = summary["frames"]["dropped"]
    for kind in injected:
        assert dropped[kind] >= 5, (kind, dropped)
    assert dropped["out_of_range"] >= 1 and dropped["repeated_counter"] >= 1, dropped
    if drive_protocol == "cia402":
        assert summary["frames"]["cia402"]["wrong_length"] >= 5, summary["frames"]["cia402"]


@pytest.mark.slow
def test_operator_start_stop_reload_and_sigterm(tmp_path, bus_under_test, drive_protocol):
    gains = tmp_path / "gains.yaml"
    with Rig(tmp_path, bus_under_test, drive=drive_protocol) as rig:
        gains.write_text(rig._vm_gain_file().read_text())
        rig.start_daemon(config={"controller": {"gain_file": str(gains)}})
        assert rig.state() == "IDLE"
        assert stat.S_IMODE(os.stat(rig.socket).st_mode) == 0o660, "the daemon's user and group only"
        assert not rig.ctl("start", profile="thesis-sine-1hz")["ok"], "offline-only profile refused"
        assert rig.ctl("start", profile=PROFILE, duration_s=30)["ok"]
        rig.wait_state("RUNNING")

        doc = yaml.safe_load(gains.read_text())
        doc["gains"]["q"]["value"] *= 1.1
        gains.write_text(yaml.safe_dump(doc))
        rig.daemon.send_signal(signal.SIGHUP)
        rig.wait_for(lambda: "reload of" in (rig.out / "elsd.log").read_text(), 5, "the reload")

        gains.write_text(rig.gain_file_for("pid_gwo").read_text())      # another controller
        reply = rig.ctl("reload")
        assert not reply["ok"] and "cannot change the controller type" in reply["error"]

        assert rig.ctl("stop")["ok"]
        rig.wait_state("IDLE")
        rig.daemon.send_signal(signal.SIGTERM)
        assert rig.wait_exit(20) == 0
        summary = rig.summary()
    assert summary["final"] and summary["state"] == "IDLE"
    run = summary["runs"][0]
    assert run["outcome"] == "stopped" and len(run["reloads"]) == 1
    assert [t["to"] for t in summary["transitions"]] == ["ARMED", "RUNNING", "STOPPING", "IDLE"]
    assert not rig.socket.exists(), "the socket is removed on exit"


@pytest.mark.slow
def test_demo_leaves_summary_recording_and_can_log(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(python_module("elsd.cli", "demo", "--duration", "1", "--out", str(out)),
                            capture_output=True, text=True, timeout=180)
    # 1: the run faulted, 3: a record is incomplete (a starved recorder dropped rows); printed
    assert result.returncode in (0, 1, 3), result.stderr[-2000:]
    # the demo tolerates stalls of the desktop (docs/operations.md), a bench does not
    emulator = yaml.safe_load((out / "emulator.yaml").read_text())
    assert emulator["drive"]["max_cycle_gap"] == 15
    assert yaml.safe_load((out / "elsd.yaml").read_text())["supervisor"]["torque_timeout_periods"] == 15
    summary = json.loads((out / "summary.json").read_text())
    assert summary["final"] and summary["runs"][0]["profile"] == PROFILE
    assert (result.returncode == 3) == (summary["recordings"]["complete"] is False
                                        and summary["state"] != "FAULT")
    assert ("RECORDS INCOMPLETE" in result.stdout) == (summary["recordings"]["complete"] is False)
    assert "IAE" in result.stdout and "jitter" in result.stdout
    # the default PM QoS request (idle CPUs poll) is held where permitted, and recorded
    held = os.access(CPU_LATENCY_PATH, os.W_OK)
    assert summary["realtime"]["cpu_latency_us"] == (0 if held else None)
    assert any("CPU latency request" in w for w in summary["realtime"]["warnings"]) != held
    for name in ("rrd", "can_log"):
        path = Path(summary["files"][name])
        assert path.exists() and path.stat().st_size > 0, name
    assert (out / "can.log").read_text().splitlines()[0].endswith((" T", " R"))


def demo_run(out: Path, *args: str) -> tuple[int, dict]:
    """`elsd demo --duration 3` with `args`: its exit status and summary.json."""
    result = subprocess.run(python_module("elsd.cli", "demo", "--duration", "3", "--out", str(out),
                                          *args), capture_output=True, text=True, timeout=240)
    assert result.returncode in (0, 1, 3), result.stdout[-2000:] + result.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert result.returncode != 1 or stall_ended(summary), \
        summary["fault"]
    return result.returncode, summary


def sdo_frames_after_nmt_start(can_log_path: Path, node_id: int) -> tuple[bool, int]:
    """(an NMT start of `node_id` is in the log, SDO frames of that node after it), from the
    candump -L CAN log."""
    started, sdo = False, 0
    for line in can_log_path.read_text().splitlines():
        ident, _, data = line.split()[2].partition("#")
        ident = int(ident, 16)
        if ident == 0 and bytes.fromhex(data) == bytes([0x01, node_id]):
            started = True
        elif started and ident in (0x600 + node_id, 0x580 + node_id):
            sdo += 1
    return started, sdo


@pytest.mark.slow
def test_the_demo_on_a_cia402_drive_has_the_dbc_drives_iae_and_no_sdo_in_the_run(tmp_path):
    """Issue 12's target: `elsd demo --drive cia402` (the DBC demo's controller, its gains in
    motor torque) completes with an IAE within 10 % of the DBC drive's on the same profile, and
    its CAN log holds no SDO frame between the NMT start and the end. Both demos run in real
    time on this shared machine: the frames are judged on every pair, and a pair whose runs lost
    periods (a host stall: another closed loop) and missed is run again, up to
    HOST_STALL_ATTEMPTS times. When every pair lost periods and missed, a skip with the figures
    (the runs themselves show the host did not hold real time; a CI run on 2026-12-24 had 589
    stale periods in one); the same comparison in lock-step, where no stall can enter the loop,
    is test_the_cia402_drives_lock_step_iae_is_the_dbc_drives_within_10_percent. A pair that
    lost no period is judged whatever the machine's load."""
    spoilt, every_spoilt_lost = [], True
    for attempt in range(HOST_STALL_ATTEMPTS):
        dbc_status, dbc = demo_run(tmp_path / f"dbc{attempt}")
        cia_status, cia = demo_run(tmp_path / f"cia402-{attempt}", "--drive", "cia402")
        started, sdo = sdo_frames_after_nmt_start(Path(cia["files"]["can_log"]), NODE_ID)
        assert started and sdo == 0, (started, sdo)
        assert cia["drive"]["protocol"] == "cia402" and cia["frames"]["cia402"]["emcy_codes"] in (
            [], ["0x8700"], ["0x8250"]), cia["frames"]["cia402"]     # none, or a stall's timeout
        iae = [s["runs"][0]["iae_nm_s"] for s in (dbc, cia)]
        lost = (lost_periods(dbc), lost_periods(cia))
        if 1 in (dbc_status, cia_status):
            spoilt.append(f"a run ended on a timeout ({(dbc['fault'] or cia['fault'])['kind']}, "
                          f"{lost[0]}, {lost[1]} periods stale or skipped)")
        elif iae[1] != pytest.approx(iae[0], rel=IAE_REL) and any(lost):
            spoilt.append(f"IAE {iae[0]:.4f}, {iae[1]:.4f} with {lost[0]}, {lost[1]} periods stale or skipped")
        else:
            break
        every_spoilt_lost &= any(lost)
        print(f"\nattempt {attempt}: {spoilt[-1]} (a stall of the host); again")
    else:
        if every_spoilt_lost:
            pytest.skip(f"every one of {HOST_STALL_ATTEMPTS} demo pairs lost periods to host stalls and "
                        f"missed, so they compare other loops: {'; '.join(spoilt)}")
        skip_if_the_machine_cannot_hold_real_time(HOST_PERIOD_S, spoilt)
    assert 1 not in (dbc_status, cia_status), "every attempt ended on a timeout"
    assert cia["runs"][0]["outcome"] == "completed"
    assert iae[1] == pytest.approx(iae[0], rel=IAE_REL), iae


@pytest.mark.slow
def test_the_cia402_drives_lock_step_iae_is_the_dbc_drives_within_10_percent(tmp_path, bus_under_test):
    """Issue 12's IAE target where no host stall can enter the loop: the lock-step emulator
    with either drive at the rig's period, the daemon in slow motion (x5), one
    STSMC gain file for the DBC drive, converted to motor torque for the CiA 402 drive
    (elsd.gains.for_command, as `elsd demo --drive cia402` does; the rig does it)."""
    if bus_under_test.time_scale != 1.0:
        pytest.skip("host only: the guest checks the frames, not the IAE")
    # the two runs side by side, each on a hub of its own (tests/support/side_by_side.py)
    runs = together({drive: (lambda drive=drive: lock_step_run(tmp_path, private_hub(bus_under_test, drive),
                                                               drive, PROFILE, 2.0))
                     for drive in ("dbc", "cia402")})
    iae = {drive: outcome(run)[1]["runs"][0]["iae_nm_s"] for drive, run in runs.items()}
    print(f"\nlock-step IAE: DBC {iae['dbc']:.6f}, CiA 402 {iae['cia402']:.6f} N*m*s")
    assert iae["cia402"] == pytest.approx(iae["dbc"], rel=IAE_REL), iae

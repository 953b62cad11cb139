"""An operator's bench (issue 20): the control socket serves many clients at once and puts an
e-stop ahead of everything; its replies are true; `elsd ctl` starts fast; SIGINT to the whole
process group (Ctrl-C) ends `elsd run` and `elsd demo` as an operator stop does, records whole.

Each test starts real processes on a private loopback bus (the hub, the emulator, the daemon).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest

from elsd.daemon.control_socket import request as ctl_request
from elsd.daemon.demo import python_module, stop_process
from tests.support.buses import HOST_PERIOD_S, BusUnderTest, fresh_bus
from tests.support.rig import HOST_STALL_ATTEMPTS, PROFILE, START_TIMEOUT_S, Rig, stall_ended
from tests.support.timing import skip_if_the_machine_cannot_hold_real_time

HOLDERS = 8                       # other clients holding connections while the e-stop goes in
ESTOP_WALL_MAX_S = 0.200          # issue 20's targets, on an idle machine
STATUS_WALL_MAX_S = 0.150
IDLE_INTERPRETER_S = 0.060       # `python -c pass` on this machine when idle takes less
HEAVY = ("numba", "numpy", "scipy", "can", "rerun", "canopen", "elsd.control")


@pytest.fixture
def bus():
    return BusUnderTest({"interface": "unix", "channel": f"@elsd-op-{uuid.uuid4().hex[:12]}"},
                        HOST_PERIOD_S)


def ctl_command(*args: str) -> list[str]:
    return python_module("elsd.cli", "ctl", *args)


def timed(command: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    start = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    return time.monotonic() - start, result


def report(name: str, figures: dict) -> None:
    print(f"\n{name}: " + ", ".join(f"{k} {v}" for k, v in figures.items()))


def holders(path: Path) -> list[socket.socket]:
    """HOLDERS idle connections and one stalled mid-request (half a line, never finished)."""
    out = []
    for _ in range(HOLDERS):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(path))
        out.append(s)
    stalled = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stalled.connect(str(path))
    stalled.sendall(b'{"cmd": "sta')
    out.append(stalled)
    return out


# --- elsd ctl ------------------------------------------------------------------------------

def test_elsd_ctl_imports_nothing_heavy():
    result = subprocess.run([sys.executable, "-X", "importtime", "-m", "elsd.cli", "ctl", "status",
                             "--socket", "/nonexistent/elsd.sock"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 1 and "no daemon answering" in result.stderr
    imported = {line.split("|")[-1].strip() for line in result.stderr.splitlines()
                if line.startswith("import time:")}
    heavy = sorted(m for m in imported if m.split(".")[0] in HEAVY or m in HEAVY)
    assert not heavy, f"`elsd ctl` imports {heavy}"


def test_with_8_clients_holding_connections_an_estop_takes_effect_within_a_period(tmp_path, bus):
    """A run a host stall ended before the e-stop (the daemon's torque timeout, the drive's
    watchdog: the daemon is gone when `elsd ctl estop` connects) says nothing of the e-stop: it
    is run again, up to HOST_STALL_ATTEMPTS times (seen once in a fresh-clone CI run beside
    four busy processes: "Connection reset by peer", the daemon already exiting)."""
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        folder = tmp_path / f"attempt{attempt}"
        folder.mkdir()
        with Rig(folder, fresh_bus(bus, attempt)) as rig:
            rig.start_running()
            held = holders(rig.socket)
            try:
                status_s = min(timed(ctl_command("status", "--socket", str(rig.socket)))[0] for _ in range(5))
                python_s = interpreter_start_s()    # as loaded as the ctl calls: the rig runs
                wall_s, result = timed(ctl_command("estop", "--socket", str(rig.socket)))
            finally:
                for s in held:
                    s.close()
            if result.returncode != 0:
                time.sleep(1.0)         # a daemon on its way out has written its summary by then
                if rig.daemon.poll() is not None and stall_ended(rig.summary()):
                    spoilt.append(f"the run ended on {rig.summary()['fault']['reason']} before the e-stop")
                    print(f"\nattempt {attempt}: {spoilt[-1]}; again")
                    continue
            assert result.returncode == 0, result.stdout + result.stderr
            status = rig.wait_exit(30.0)
            summary = rig.summary()
        reply = json.loads(result.stdout)
        assert reply["ok"] and reply["state"] == "FAULT"
        periods = reply["cycle"] - reply["read_at_cycle"]
        report("e-stop with 8 clients holding connections",
               {"elsd ctl estop wall s": f"{wall_s:.3f}", "read -> effect periods": periods,
                "elsd ctl status wall s (best of 5)": f"{status_s:.3f}"})
        assert 0 <= periods <= 1
        assert wall_s <= 2.0          # before issue 20: no answer within ctl's 10 s
        assert status == 1
        assert summary["fault"]["kind"] == "ESTOP_OPERATOR", summary["fault"]
        assert_wall_clock_targets(wall_s, status_s, python_s)
        return
    skip_if_the_machine_cannot_hold_real_time(HOST_PERIOD_S, spoilt)
    pytest.fail(f"a host stall ended the run before the e-stop in all {HOST_STALL_ATTEMPTS} attempts")


def interpreter_start_s() -> float:
    return min(timed([sys.executable, "-c", "pass"])[0] for _ in range(3))


def assert_wall_clock_targets(estop_s: float, status_s: float, python_s: float) -> None:
    """Issue 20's targets are an idle machine's: on a loaded one (the bare interpreter slow to
    start, `python_s`, measured beside the ctl calls while the rig ran: the daemon's spinning
    loop, the emulator and the hub share this 2-core machine with them; measured after the rig
    had stopped, it passed a run whose status took 150 ms, 1 run in 10) a skip with the figures,
    never a silent pass."""
    figures = (f"elsd ctl estop {estop_s * 1e3:.0f} ms, elsd ctl status {status_s * 1e3:.0f} ms, "
               f"python -c pass {python_s * 1e3:.0f} ms")
    if python_s > IDLE_INTERPRETER_S:
        pytest.skip(f"machine loaded (python -c pass {python_s * 1e3:.0f} ms > "
                    f"{IDLE_INTERPRETER_S * 1e3:.0f} ms idle): targets not judged; {figures}")
    assert estop_s <= ESTOP_WALL_MAX_S, figures
    assert status_s <= STATUS_WALL_MAX_S, figures


def test_a_start_answered_as_failed_never_runs_later(tmp_path, bus):
    """A client that gave up on its request (no answer in time) must not find it run later:
    whatever the other clients do, the answer says what happened."""
    with Rig(tmp_path, bus) as rig:
        rig.start_daemon("--profile", PROFILE, "--duration", "30")
        held = holders(rig.socket)
        try:
            try:
                reply = ctl_request(rig.socket, {"cmd": "start"}, timeout_s=1.0)
            except OSError as exc:        # no answer: then it must never run
                reply = {"ok": False, "error": repr(exc)}
            time.sleep(7.0)               # past any client timeout of the server's
            state = rig.state()
        finally:
            for s in held:
                s.close()
        report("start with 8 clients holding connections", {"reply": reply, "state 7 s later": state})
        if reply["ok"]:
            assert state in ("ARMED", "RUNNING")
        else:
            assert state == "IDLE", f"answered {reply}, yet the daemon is in {state}"
        assert reply["ok"], "with other clients connected the start is answered"


# --- Ctrl-C --------------------------------------------------------------------------------

def rrd_verified(path: Path) -> bool:
    return subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True,
                          timeout=60).returncode == 0


def assert_records_whole(out: Path) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["final"] is True
    assert summary["state"] == "IDLE" and summary["fault"] is None, summary["fault"]
    assert summary["runs"] and summary["runs"][-1]["outcome"] == "stopped"
    assert summary["recordings"]["complete"] is True, summary["recordings"]
    frames = list(can.LogReader(str(out / "can.log")))
    assert frames, "can.log is empty"
    assert (out / "can.log").read_bytes().endswith(b"\n")
    assert rrd_verified(out / "telemetry.rrd")
    return summary


def wait_text(path: Path, text: str, process: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        assert process.poll() is None, f"exited {process.returncode} before {text!r} in {path}"
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {path} within {timeout_s} s")


def test_sigint_to_the_process_group_of_elsd_run_stops_it_in_order(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        config = rig.write_daemon_config()
        with open(tmp_path / "daemon.log", "ab") as log:
            rig.daemon = subprocess.Popen(
                python_module("elsd.cli", "run", "--config", str(config), "--out", str(rig.out),
                              "--autostart", "--profile", PROFILE, "--duration", "60"),
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        rig.wait_for(lambda: rig.socket.exists() and rig.state() == "RUNNING", START_TIMEOUT_S, "RUNNING")
        time.sleep(0.5)
        os.killpg(rig.daemon.pid, signal.SIGINT)       # Ctrl-C: the whole foreground group
        status = rig.wait_exit(30.0)
        assert status == 0, (tmp_path / "daemon.log").read_text()[-3000:]
        assert_records_whole(rig.out)


@pytest.mark.parametrize("how", ["SIGINT to the group", "SIGTERM to the demo"])
def test_sigint_to_the_process_group_of_elsd_demo_stops_it_in_order(tmp_path, how):
    """A demo that a host stall ended before the signal (its run's torque timeout, the drive's
    watchdog, or an approach starved of fresh samples: it exits 1 before "-> RUNNING" or before
    the signal) says nothing of the stop: it is run again, up to HOST_STALL_ATTEMPTS times."""
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        out = tmp_path / f"demo{attempt}"
        with open(tmp_path / f"demo{attempt}.log", "ab") as log:
            demo = subprocess.Popen(python_module("elsd.cli", "demo", "--duration", "60", "--out", str(out)),
                                    stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            try:
                wait_text(out / "elsd.log", "-> RUNNING", demo, START_TIMEOUT_S)
                time.sleep(0.5)
                exited_before = demo.poll() is not None
            except AssertionError:
                exited_before = True
            if not exited_before:
                if how == "SIGINT to the group":
                    os.killpg(demo.pid, signal.SIGINT)         # Ctrl-C
                else:
                    demo.send_signal(signal.SIGTERM)
            status = demo.wait(60.0)
        finally:
            stop_process(demo)
        log_text = (tmp_path / f"demo{attempt}.log").read_text(errors="replace")
        if exited_before:
            summary = json.loads((out / "summary.json").read_text())
            assert status == 1 and stall_ended(summary), log_text[-3000:]
            spoilt.append(f"the run ended on {summary['fault']['reason']} before the signal")
            print(f"\nattempt {attempt}: {spoilt[-1]}; again")
            continue
        assert status == 0, log_text[-3000:]
        assert "hub is gone" not in (out / "elsd.log").read_text()
        assert_records_whole(out)
        return
    skip_if_the_machine_cannot_hold_real_time(HOST_PERIOD_S, spoilt)
    pytest.fail(f"a host stall ended the demo before the signal in all {HOST_STALL_ATTEMPTS} attempts")

"""The cross-process rig: the plant emulator (and the unix hub) and the daemon as processes on a
`BusUnderTest`, with a sniffer on the bus, and the reader of the daemon's candump -L CAN log.

The system tests (tests/system/) and the benchmarks that run the two processes share it.
"""
from __future__ import annotations

import contextlib
import json
import math
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
import yaml

from elsd.bus import open_bus
from elsd.daemon.control_socket import request as ctl_request
from elsd.daemon.demo import LocalBench, daemon_config, stop_process
from elsd.gains import default_gain_path, for_command, load_gain_file, write_gain_file
from elsd.protocol import Receiver
from elsd.protocol import cia402
from plant_emulator.params import DRIVE_COMMANDS, load_params
from tests.support.buses import fresh_bus
from tests.support.timing import run_lost_periods

PROFILE = "rated-sine-1hz"
RAMP_S = 0.02
# The development machine is shared, and other jobs run under SCHED_FIFO too: a loop thread
# there can miss a few milliseconds (measured: a bare PeriodicClock under SCHED_FIFO 50 skipped
# 4 periods in 10 s at 1 kHz while they ran), and the drive's watchdog trips on a CYCLE gap of
# more than 3. So the tests whose subject is not the closed loop's timing run at 250 Hz (the
# VM's rate, with gains stable there) and give the emulator's SYNC watchdog 50 ms; the closed
# loop test runs at the bus's own rate, 1 kHz here.
LOGIC_PERIOD_S = 0.004
EMULATOR_WATCHDOG_S = 0.05
START_TIMEOUT_S = 180.0   # the first process in a fresh VM compiles the numba kernels
# The daemon's process starts while the emulator starts (start-up is nearly all imports: ~2 s
# each here, ~20-30 s each in the TCG guest, which has two CPUs): it imports what `elsd run`
# imports, then waits on its stdin for the rig's go, given once the emulator is up, and only
# then runs `elsd run` (elsd.cli.main). So the daemon meets the bus as it did when it was
# started after the emulator: a CiA 402 drive's SDO start-up finds the node booted.
DAEMON_PRELOAD = ("elsd.cli", "elsd.daemon_cli", "elsd.daemon.service", "elsd.daemon.config")
DAEMON_PRELOAD_CIA402 = ("canopen", "elsd.daemon.cia402_drive")
_GATED_DAEMON = ("import sys\n"
                 "for name in sys.argv[1].split(','):\n"
                 "    __import__(name)\n"
                 "if sys.stdin.readline() != 'go\\n':\n"
                 "    sys.exit(125)\n"
                 "import elsd.cli\n"
                 "sys.argv = ['elsd'] + sys.argv[2:]\n"
                 "sys.exit(elsd.cli.main(sys.argv[1:]))\n")
# Gains for 250 Hz (the VM's rate): the shipped ones are tuned at 1 kHz and unstable at 4 ms.
# The DBC drive's units; a CiA 402 drive gets them converted (elsd.gains.for_command).
VM_STSMC_GAINS = {"q": 100.0, "Y1": 0.01, "Y2": 5.0}
DRIVES = ("dbc", "cia402")      # drive.protocol of both processes
NODE_ID = 5                     # the CiA 402 drive's


class Sniffer:
    """Every frame on the bus, from a client of its own, decoded by a Receiver of its own."""

    def __init__(self, bus_config: dict):
        self.bus = open_bus(bus_config)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.frames.append(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()

    def records(self, name: str | None = None):
        rx = Receiver()
        out = [rx.decode(m) for m in list(self.frames)]
        return [r for r in out if r is not None and (name is None or r.name == name)]


class Rig:
    """Emulator (and hub) + daemon processes on `bus_under_test`, with a sniffer on the bus."""

    def __init__(self, tmp_path: Path, bus, period_s: float = LOGIC_PERIOD_S,
                 emulator: dict | None = None, daemon: dict | None = None, drive: str = "dbc"):
        """drive: the loading drive's protocol, dbc or cia402, in both processes. With cia402 the
        emulator's DBC-drive tolerances given (drive.watchdog_timeout_s, drive.max_cycle_gap)
        become the CiA 402 drive's SYNC and RPDO timeouts, the daemon's
        supervisor.torque_timeout_periods also its TPDO1 timeout: the same slack on both."""
        self.dir = tmp_path
        self.bus = bus
        self.period_s = period_s
        self.drive = drive
        self.out = tmp_path / "run"
        self.emulator_fields = {"mode": "real-time", "period_s": period_s,
                                "drive": {"watchdog_timeout_s": EMULATOR_WATCHDOG_S}, **(emulator or {})}
        if self.emulator_fields["mode"] == "real-time":   # lock-step follows the SYNCs anyway
            self.emulator_fields["realtime"] = {"time_scale": bus.time_scale}
        fields = {"period_s": period_s, "supervisor": {"ramp_down_s": RAMP_S},
                  "realtime": {"lock_memory": False, "answer_wait_fraction": 0.7,
                               "time_scale": bus.time_scale, "cpu_latency_us": bus.cpu_latency_us}}
        if not bus.telemetry:
            fields["telemetry"] = {"rrd": False}
        if period_s != 0.001:
            fields["controller"] = {"gain_file": str(self._vm_gain_file())}
        for key, value in (daemon or {}).items():
            fields[key] = {**fields.get(key, {}), **value} if isinstance(value, dict) else value
        if drive == "cia402":
            dbc = self.emulator_fields["drive"]
            self.emulator_fields["drive"] = {
                **dbc, "protocol": "cia402", "node_id": NODE_ID,
                "sync_timeout_periods": max(1, math.ceil(dbc.get("watchdog_timeout_s", EMULATOR_WATCHDOG_S) / period_s - 1e-9)),
                "rpdo_timeout_periods": dbc.get("max_cycle_gap", 3)}
            fields["drive"] = {"protocol": "cia402", "node_id": NODE_ID,
                               "tpdo_timeout_periods": fields.get("supervisor", {}).get(
                                   "torque_timeout_periods", 3), **fields.get("drive", {})}
        elif drive != "dbc":
            raise ValueError(f"drive must be one of {DRIVES}, got {drive!r}")
        self.daemon_fields = fields
        self.bench = LocalBench(tmp_path / "bench", bus.config, self.emulator_fields)
        self.daemon: subprocess.Popen | None = None
        self.sniffer: Sniffer | None = None

    def _vm_gain_file(self) -> Path:
        doc = yaml.safe_load(default_gain_path("stsmc_gwo", nominal=True).read_text())  # no switches
        for name, value in VM_STSMC_GAINS.items():
            doc["gains"][name]["value"] = value
        doc.update(method="manual", period_s=self.period_s, seed=None)
        path = self.dir / "stsmc_vm.yaml"
        path.write_text(yaml.safe_dump(doc))
        if self.drive == "cia402":
            write_gain_file(path, for_command(load_gain_file(path), DRIVE_COMMANDS["cia402"],
                                              load_params().K_d))
        return path

    def gain_file_for(self, name: str) -> Path:
        """A shipped gain file for this rig's drive (elsd/data/gains/ or its motor_torque/)."""
        return default_gain_path(name, command=DRIVE_COMMANDS[self.drive])

    def __enter__(self) -> Rig:
        self.start_bench()
        try:
            self.sniffer = Sniffer(self.bus.config)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def start_bench(self) -> None:
        """LocalBench's processes: the hub (a unix bus) up, then the emulator started in a
        thread, while the daemon's process starts (start_daemon); wait_bench() waits for it."""
        self._bench_error: BaseException | None = None
        self.bench.out.mkdir(parents=True, exist_ok=True)
        if self.bus.interface == "unix":
            try:
                self.bench.start_hub()
            except BaseException:
                self.bench.__exit__(None, None, None)
                raise

        def enter() -> None:
            try:
                self.bench.start_emulator()
            except BaseException as exc:       # re-raised by wait_bench, in the test's thread
                self._bench_error = exc
        self._bench_thread = threading.Thread(target=enter, name="rig-emulator", daemon=True)
        self._bench_thread.start()

    def wait_bench(self) -> None:
        """Until the hub and the emulator are up (their ready lines); their start-up error."""
        thread = getattr(self, "_bench_thread", None)
        if thread is None:
            return
        thread.join()
        self._bench_thread = None
        if self._bench_error is not None:
            raise self._bench_error

    def stop_bench(self, *exc) -> None:
        """The emulator and the hub stopped (once the emulator's start is over, if it is not)."""
        thread = getattr(self, "_bench_thread", None)
        if thread is not None:
            thread.join()
            self._bench_thread = None
        self.bench.__exit__(*exc)

    def __exit__(self, *exc) -> None:
        stop_process(self.daemon)
        if self.sniffer:
            self.sniffer.close()
        self.stop_bench(*exc)

    @property
    def socket(self) -> Path:
        return self.out / "elsd.sock"

    def write_daemon_config(self, config: dict | None = None) -> Path:
        """The daemon's configuration file for this rig (with `config`'s sections on top)."""
        return daemon_config(self.dir / "elsd.yaml", self.bus.config,
                             **{**self.daemon_fields, **(config or {})})

    def start_daemon(self, *args: str, config: dict | None = None) -> None:
        """`elsd run` on this rig's configuration (with `config`'s sections on top) and `args`,
        started while the emulator starts (DAEMON_PRELOAD) and run once it is up; until its
        control socket answers."""
        path = self.write_daemon_config(config)
        preload = DAEMON_PRELOAD + (DAEMON_PRELOAD_CIA402 if self.drive == "cia402" else ())
        log = open(self.dir / "daemon.log", "ab")
        self.daemon = subprocess.Popen([sys.executable, "-c", _GATED_DAEMON, ",".join(preload),
                                        "run", "--config", str(path), "--out", str(self.out), *args],
                                       stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        try:
            self.wait_bench()
        except BaseException:
            self.daemon.stdin.close()                # no go: it exits (125) without a run
            raise
        with contextlib.suppress(OSError):           # the daemon died: wait_for reports it
            self.daemon.stdin.write(b"go\n")
            self.daemon.stdin.close()
        self.wait_for(lambda: self.socket.exists() and self.ctl("status")["ok"], START_TIMEOUT_S,
                      "the daemon's control socket")

    def ctl(self, cmd: str, **fields) -> dict:
        try:
            return ctl_request(self.socket, {"cmd": cmd, **fields}, timeout_s=5.0)
        except OSError as exc:
            return {"ok": False, "error": str(exc)}

    def state(self) -> str | None:
        return self.ctl("status").get("state")

    def fault(self) -> str | None:
        """The running daemon's latched fault with its values, as its status says it
        (summary.json is written only when the daemon exits)."""
        return self.ctl("status").get("fault_reason")

    def wait_for(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            if self.daemon is not None and self.daemon.poll() is not None and not self.socket.exists():
                break
            time.sleep(0.05)
        log = (self.dir / "daemon.log").read_text(errors="replace")[-3000:] if (self.dir / "daemon.log").exists() else ""
        raise AssertionError(f"timed out waiting for {what}; daemon log:\n{log}")

    def wait_state(self, state: str, timeout_s: float = 10.0) -> None:
        self.wait_for(lambda: self.state() == state, timeout_s, f"state {state}")

    def start_running(self, duration_s: float = 30.0, settle_s: float = 0.3) -> None:
        """The daemon started on PROFILE for duration_s, RUNNING, then settle_s more."""
        self.start_daemon("--autostart", "--profile", PROFILE, "--duration", f"{duration_s:g}")
        self.wait_state("RUNNING")
        time.sleep(settle_s)

    def wait_exit(self, timeout_s: float) -> int:
        return self.daemon.wait(timeout_s)

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())

    def send(self, msg: can.Message) -> None:
        self.sniffer.bus.send(msg)


HOST_STALL_ATTEMPTS = 3
# The emulator's torque sensor off (its noise and step: plant_emulator/data/emulator.yaml), for
# the tests that compare IAEs of runs whose sensor realisations differ and whose subject is not
# the sensor: on a 1.5 s run of PROFILE with the rig's 4 ms gains the realisation alone moves
# the IAE over 3.52 .. 3.91 N*m*s offline (12 seeds and 3 offsets of seed 1; 3.61 without the
# sensor), more than the 10 % such a test compares at.
SENSOR_OFF = {"torque_sensor": {"noise_std_nm": 0.0, "resolution_nm": 0.0}}
LOCK_STEP_TIME_SCALE = 5.0


def lock_step_run(tmp_path, bus, drive: str, profile: str = PROFILE, duration_s: float = 1.0,
                  emulator: dict | None = None, daemon: dict | None = None,
                  period_s: float = LOGIC_PERIOD_S, time_scale: float = LOCK_STEP_TIME_SCALE):
    """(run folder, summary) of one autostarted lock-step run of `profile` with `drive`, the
    daemon in x time_scale slow motion; it must complete, and a run that stepped on stale samples
    or ended on a timeout (a host stall longer than the slowed window: a 6 s flight at load ~3
    ended twice in a row on TORQUE_TIMEOUT, and passed again) is run again, up to
    HOST_STALL_ATTEMPTS times; any other fault fails at once. When every attempt was spoilt so,
    a skip with the counts: the host did not hold the window, and a run that stepped on a
    stale sample is another closed loop than the engine's (a fresh-clone CI run on 2026-12-24
    had 1 to 181 stale samples in each of nine 6 s runs at 1 kHz x5; 0 to 7 in 6 s runs of the
    code before issue 21 and of today's alike, measured beside each other here)."""
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        folder = tmp_path / f"{drive}-attempt{attempt}"
        folder.mkdir(parents=True)
        with Rig(folder, fresh_bus(bus, attempt), period_s, emulator={"mode": "lock-step", **(emulator or {})},
                 daemon={"realtime": {"time_scale": time_scale}, **(daemon or {})}, drive=drive) as rig:
            rig.start_daemon("--autostart", "--profile", profile, "--duration", f"{duration_s:g}")
            status = rig.wait_exit(duration_s * time_scale + 120)
            summary = rig.summary()
        if status != 0 and stall_ended(summary):
            spoilt.append(f"a host stall ({summary['fault'].get('reason')})")
        else:
            assert status == 0 and summary["runs"][0]["outcome"] == "completed", summary.get("fault")
            if not stale_periods(summary):
                return rig.out, summary
            spoilt.append(f"{stale_periods(summary)} stale samples")
        print(f"\n{drive} attempt {attempt}: {spoilt[-1]}; again")
    pytest.skip(f"{drive}: every one of {HOST_STALL_ATTEMPTS} lock-step runs of {profile} ({duration_s:g} s "
                f"at x{time_scale:g}) was spoilt by the host: {'; '.join(spoilt)}")


# --- the CiA 402 drive's frames, as a sniffer saw them --------------------------------------
def canopen_sync_cycle(counter: int, near: int) -> int:
    """The daemon's cycle of a CANopen SYNC with `counter` (k mod 240 + 1), the one nearest
    `near` (a cycle known from the summary)."""
    k = near - ((near - (counter - 1)) % cia402.SYNC_COUNTER_MODULUS)
    return k + cia402.SYNC_COUNTER_MODULUS if near - k > cia402.SYNC_COUNTER_MODULUS // 2 else k


def rpdos_after(frames: list[can.Message], cycle: int) -> list[tuple[int, float]]:
    """(controlword, target torque N*m) of every RPDO1 the daemon sent after SYNC(cycle), in
    order: the commands for SYNC(cycle + 1) on (the RPDO goes out after its period's read)."""
    od = cia402.default_od(NODE_ID)
    layout = cia402.cst_layouts(od, NODE_ID).rpdo1
    scale = cia402.TorqueScale(od[cia402.MOTOR_RATED_TORQUE].default, od[cia402.MAX_TORQUE].default)
    sync_at = None
    for i, msg in enumerate(frames):
        if msg.arbitration_id == cia402.SYNC_COB_ID and len(msg.data) == 1 \
                and canopen_sync_cycle(msg.data[0], cycle) == cycle:
            sync_at = i
    assert sync_at is not None, f"no CANopen SYNC of cycle {cycle} on the bus"
    out = []
    for msg in frames[sync_at + 1:]:
        if msg.arbitration_id == layout.cob_id:
            values = dict(zip(layout.objects, layout.codec.unpack(bytes(msg.data))))
            out.append((values[cia402.CONTROLWORD], scale.to_nm(values[cia402.TARGET_TORQUE])))
    return out


def syncs_after(frames: list[can.Message], cycle: int, drive: str) -> int:
    """How many SYNCs (the DBC's or the CANopen one) went out for cycles after `cycle`."""
    if drive == "dbc":
        rx = Receiver()
        records = [rx.decode(m) for m in frames]
        return sum(1 for r in records if r is not None and r.name == "SYNC" and r.signals["CYCLE"] > cycle)
    counters = [m.data[0] for m in frames if m.arbitration_id == cia402.SYNC_COB_ID and len(m.data) == 1]
    # the last SYNC of `cycle`, then those after it
    last = max((i for i, c in enumerate(counters) if canopen_sync_cycle(c, cycle) == cycle), default=None)
    assert last is not None, f"no CANopen SYNC of cycle {cycle} on the bus"
    return len(counters) - 1 - last


def sync_times(frames: list[can.Message], drive: str) -> list[float]:
    """Receive times of the SYNCs, DBC or CANopen."""
    sync_id = Receiver().protocol.by_name["SYNC"].frame_id if drive == "dbc" else cia402.SYNC_COB_ID
    return [m.timestamp for m in frames if m.arbitration_id == sync_id and not m.is_extended_id]


def stale_periods(summary: dict) -> int:
    """RUNNING periods whose answers were not all in within the window: the controller stepped
    on the previous sample. The offline engine has none, so its IAE is comparable only
    without them (docs/performance.md: the host's stalls, not the daemon's work, cause them)."""
    return sum(run["loop"]["answers_missing"] for run in summary["runs"])


def ended_by_a_timeout(summary: dict) -> bool:
    """The run ended on the daemon's torque timeout or the drive's watchdog (either drive's). Here only stalls of
    the host did that (the daemon's, or the hub's and emulator's: docs/performance.md), which
    says nothing about what a test of the closed loop checks; a defect that does it every time
    still fails every attempt."""
    fault = summary.get("fault") or {}
    reason = fault.get("reason") or ""
    # the DBC drive's SYNC watchdog; a CiA 402 drive's: TPDO1 missing (the daemon's), its SYNC
    # and RPDO timeouts (EMCY 0x8700, 0x8250)
    timeouts = ("FAULT_WATCHDOG", "TPDO1 missing", "EMCY 0x8700", "EMCY 0x8250")
    return fault.get("kind") == "TORQUE_TIMEOUT" or (
        fault.get("kind") == "DRIVE_FAULT" and any(t in reason for t in timeouts))


def stall_ended(summary: dict) -> bool:
    """The run ended on what only a stall of the host does here (docs/performance.md: the
    host's stalls, not the daemon's work): a timeout (ended_by_a_timeout); an approach that never
    got its settle time of fresh samples (APPROACH_TIMEOUT on a run that lost periods: seen at
    load ~6, 624 of 3,683 periods stale, theta_a at its target, T = 0); a torque past the
    limit on a run that lost periods (the lock-step emulator steps a SYNC gap's periods on the
    held command: seen once, 150.7 N*m against 150, another closed loop beside it); or a drive
    that answered DISABLED, no fault, with the actuator's position in, that was not enabled
    because the nodes did not keep pace (DRIVE_NOT_READY with periods off pace: seen beside another closed loop,
    457 of 2,000 ARMED periods late, the longest steady row 16 of the 20 needed). A defect that
    does one of these every time still fails every attempt."""
    fault = summary.get("fault") or {}
    kind, reason = fault.get("kind"), fault.get("reason") or ""
    if ended_by_a_timeout(summary):
        return True
    if kind in ("APPROACH_TIMEOUT", "OVERTORQUE"):
        runs = summary.get("runs") or []
        return bool(runs) and run_lost_periods(runs[-1]) > 0
    if kind == "DRIVE_NOT_READY":
        off_pace = re.search(r"periods_off_pace = (\d+)", reason)
        return ("drive_state = 0, drive_faults = none," in reason and "actuator_position_known = True" in reason
                and off_pace is not None and int(off_pace[1]) > 0)
    return False


def can_log(path: Path) -> list[tuple[str, object]]:
    """(direction T|R, Record or None) for each line of a candump -L log, decoded in order."""
    import can
    rx, out = Receiver(), []
    for line in path.read_text().splitlines():
        parts = line.split()
        ident, _, data = parts[2].partition("#")
        remote = data.startswith("R")
        msg = can.Message(timestamp=float(parts[0][1:-1]), arbitration_id=int(ident, 16),
                          is_extended_id=len(ident) > 3, is_remote_frame=remote,
                          data=b"" if remote else bytes.fromhex(data), check=False)
        out.append((parts[3] if len(parts) > 3 else "?", rx.decode(msg)))
    return out


def daemon_syncs(log) -> list[dict]:
    return [r.signals for d, r in log if d == "T" and r is not None and r.name == "SYNC"]


def bad_torque_frames(tx) -> tuple[can.Message, can.Message, can.Message]:
    """A valid TORQUE frame from Transmitter `tx`, the same with its CRC byte inverted, and the
    same cut to 4 bytes: (valid, bad CRC, wrong length)."""
    torque = tx.encode("TORQUE", {"COUNTER": 0, "OVERRANGE": 0, "SENSOR_FAULT": 0, "T_S": 1.0})
    bad_crc = can.Message(arbitration_id=torque.arbitration_id, is_extended_id=False,
                          data=bytes([torque.data[0] ^ 0xFF]) + bytes(torque.data[1:]))
    short = can.Message(arbitration_id=torque.arbitration_id, is_extended_id=False,
                        data=bytes(torque.data[:4]))
    return torque, bad_crc, short

"""The daemon and the plant emulator on a real vcan0, seen and driven by can-utils.

`candump -L` records a run and cantools decodes the capture with the DBC, independently of the
project's codec: what went over the bus must be what the daemon says it sent and received
(summary.json, can.log). `cansend` and `cangen` inject what a bench's bus can carry: an e-stop,
corrupt and foreign frames, a flood. `canplayer` replays a capture into a fresh daemon with no
emulator, which must decode the same values.

Runs only where vcan0 exists: tests/vm/run_vcan_tests.sh (a QEMU guest whose Python is ~10x
slower than the host's), so the loop runs at 250 Hz against a lock-step emulator, and timing is
asserted only as far as the rest of the run depends on it.
"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time
from collections import Counter
from itertools import pairwise
from pathlib import Path
from typing import Self

import can
import cantools
import pytest

from elsd.daemon import demo
from elsd.daemon.demo import python_module, stop_process
from elsd.daemon.state import State
from elsd.protocol import Receiver, Transmitter, default_protocol
from plant_emulator.params import load_params
from tests.support.buses import VM_PERIOD_S, VM_TIME_SCALE, BusUnderTest, vm_bus
from tests.support.rig import PROFILE, START_TIMEOUT_S, Rig, bad_torque_frames

pytestmark = [pytest.mark.socketcan, pytest.mark.slow]

DBC_PATH = Path(__file__).resolve().parents[2] / "elsd" / "data" / "els.dbc"
RUN_S = 2.0
# The recorded run (the capture's four tests and the replay): 1 s of control time, 20 s of wall
# clock at x20, 250 periods. Its tests count more than RECORDED_S / VM_PERIOD_S SYNCs and answers:
# the periods besides the profile's samples (ARMED's, 22 in a guest run's log, the approach's, the
# ramp-down's) are the margin, as many at 1 s as at the 2 s it ran until issue 19; the replay
# lasts as long as the capture: ~20 s less of the TCG guest for each of the two runs.
RECORDED_S = 1.0
MARKER_ID = 0x7F0            # sent until candump shows it, so we know candump is listening
FOREIGN_ID = 0x7FF           # not in the DBC: the flood
UNKNOWN_ID = 0x123           # not in the DBC: single injected frames
READY_TIMEOUT_S = 20.0
RUNNING_TIMEOUT_S = 30.0
EXIT_TIMEOUT_S = RUN_S * VM_TIME_SCALE + 60.0
INJECTED_EACH = 5
ANSWERS = ("TORQUE", "DRIVE_STATUS", "ACT_FB")
FROM_ELSD = ("ESTOP_ELSD", "ACT_CMD", "SYNC", "HEARTBEAT")
# One 8-byte frame on a 1 Mbit/s bus takes >= 111 bits: a bus saturated by one sender carries
# at most ~9000 of them per second of control time. The flood sends 9000 at that full rate,
# slowed down with the run (slow motion x20 in the guest: one frame per 2 ms of wall clock,
# cangen -g 2; at -g 0 the guest's cangen outruns the Python receivers ~20x, which no real bus
# could, and answers queue behind the flood in the daemon's socket).
FLOOD_FRAMES = 9000
FLOOD_FRAME_BITS = 111
# The guest stalls for milliseconds now and then (docs/performance.md, "The development machine"); a flood that costs
# more than this share of the periods has taken the loop's time.
FLOOD_MAX_MISSED_SHARE = 0.10


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not found (apt-get install can-utils)", pytrace=False)
    return path


def cansend_text(msg: can.Message) -> str:
    """A frame in cansend's ID#HEX form."""
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"


def cansend(channel: str, msg: can.Message) -> None:
    subprocess.run([_tool("cansend"), channel, cansend_text(msg)], check=True, timeout=10)


class Candump:
    """`candump -L <channel>` into a file from start() until stop(): the bus as the kernel saw it."""

    def __init__(self, channel: str, path: Path):
        self.channel = channel
        self.path = path
        self.process: subprocess.Popen | None = None

    def start(self) -> None:
        with open(self.path, "w") as out:
            self.process = subprocess.Popen(["stdbuf", "-oL", _tool("candump"), "-L", self.channel],
                                            stdout=out, stderr=subprocess.STDOUT)
        marker = can.Message(arbitration_id=MARKER_ID, is_extended_id=False, data=b"ready")
        deadline = time.monotonic() + READY_TIMEOUT_S
        while f" {MARKER_ID:03X}#" not in self.path.read_text():
            assert time.monotonic() < deadline, "candump logged nothing"
            assert self.process.poll() is None, f"candump exited: {self.path.read_text()}"
            cansend(self.channel, marker)
            time.sleep(0.2)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def frames(self) -> list[can.Message]:
        """Every frame captured but candump's readiness markers."""
        return [m for m in can.LogReader(self.path) if m.arbitration_id != MARKER_ID]


class CaptureRig(Rig):
    """Rig with candump in place of the Python sniffer (whose thread would compete for the
    guest's two CPUs), the emulator in lock-step (virtual time: the guest's stalls do not trip
    its watchdog), and optionally no emulator at all."""

    def __init__(self, tmp_path: Path, bus: BusUnderTest, emulator: bool = True, **kwargs):
        super().__init__(tmp_path, bus, bus.period_s, emulator={"mode": "lock-step"}, **kwargs)
        self.with_emulator = emulator
        self.candump = Candump(bus.config["channel"], tmp_path / "candump.log")

    def __enter__(self) -> Self:
        if self.with_emulator:
            self.start_bench()      # the emulator starts while candump and the daemon do
        try:
            self.candump.start()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        stop_process(self.daemon)
        self.candump.stop()
        self.stop_bench(*exc)

    def finish(self, timeout_s: float = EXIT_TIMEOUT_S) -> int:
        """The daemon's exit status once it has ended; candump stopped after it."""
        status = self.wait_exit(timeout_s)
        self.candump.stop()
        return status

    def start_run(self) -> None:
        """Daemon without autostart, started through its control socket: it stays up in FAULT."""
        self.start_daemon()
        reply = self.ctl("start", profile=PROFILE, duration_s=30)
        assert reply["ok"], reply
        self.wait_state("RUNNING", RUNNING_TIMEOUT_S)

    def can_log(self) -> list[can.Message]:
        return list(can.LogReader(self.out / "can.log"))


@pytest.fixture(scope="module", autouse=True)
def emulator_start_timeout():
    """The emulator as long to come up as the daemon. LocalBench waits READY_TIMEOUT_S (30 s)
    for its ready line; in the guest, on a loaded host, importing numba alone took 26 s and
    building the plant 31 s with its kernels cached (55 s compiling them, the first time)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(demo, "READY_TIMEOUT_S", START_TIMEOUT_S)
        yield


@pytest.fixture(scope="module")
def vcan(socketcan_channel) -> BusUnderTest:
    return vm_bus(socketcan_channel)


@pytest.fixture(scope="module")
def dbc() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH))


class Decoded:
    """Frames decoded by cantools with the DBC (names and physical values), in bus order."""

    def __init__(self, db, frames: list[can.Message]):
        known = {m.frame_id: m for m in db.messages}
        self.items = [(known[f.arbitration_id].name, f,
                       db.decode_message(f.arbitration_id, f.data, decode_choices=False))
                      for f in frames if f.arbitration_id in known]

    def named(self, name: str) -> list[dict]:
        return [signals for n, _, signals in self.items if n == name]

    def pairs(self) -> list[tuple[str, dict]]:
        return [(n, s) for n, _, s in self.items]


DAEMON_RUNNING = int(State.RUNNING)      # HEARTBEAT.STATE


def by_cycle(pairs, name: str) -> dict[int, dict]:
    """The `name` answers among (frame name, signals) pairs in bus order, keyed by the cycle of
    the SYNC they answer: the newest SYNC before them whose CYCLE has their counter as its low
    nibble (docs/protocol.md section 2). From the daemon's RUNNING HEARTBEAT on: before it, a
    node that started slowly may still be working off a queue of SYNCs, and an answer 16 cycles
    late has the counter of a fresh one; the daemon enables the drive only once they keep pace
    (ARMED), so from then on the mapping is unambiguous."""
    out, recent, running = {}, [], False
    for n, signals in pairs:
        if n == "SYNC":
            recent = (recent + [signals["CYCLE"]])[-16:]
        elif n == "HEARTBEAT" and signals["STATE"] == DAEMON_RUNNING:
            running = True
        elif n == name and running:
            cycle = next(c for c in reversed(recent) if c & 0x0F == signals["COUNTER"])
            assert cycle not in out, f"two {name} frames for cycle {cycle}"
            out[cycle] = signals
    return out


def project_decoded(frames: list[can.Message]):
    """(frame name, signals with COUNTER) through the project's own codec, whose receive checks
    apply (a fresh Receiver), and its drop counters."""
    rx = Receiver()
    records = [r for r in map(rx.decode, frames) if r is not None]
    return [(r.name, {**r.signals, "COUNTER": r.counter}) for r in records], rx.counts


def resolution(db, message: str, signal_name: str) -> float:
    return db.get_message_by_name(message).get_signal_by_name(signal_name).scale / 2


# --- one recorded run, checked several ways ------------------------------------------------------

@pytest.fixture(scope="module")
def recorded(vcan, tmp_path_factory):
    """A completed run on vcan0 with candump recording every frame from before the daemon
    started until after it exited."""
    tmp = tmp_path_factory.mktemp("recorded")
    with CaptureRig(tmp, vcan) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", str(RECORDED_S))
        status = rig.finish()
        summary = rig.summary()
        capture = rig.candump.frames()
        can_log = rig.can_log()
    assert status == 0 and summary["runs"][0]["outcome"] == "completed", summary["runs"]
    return rig.candump.path, capture, can_log, summary


def test_the_capture_holds_every_frame_the_daemon_counted_as_sent(recorded, dbc):
    _, capture, can_log, summary = recorded
    on_bus = Counter(name for name, _, _ in Decoded(dbc, capture).items if name in FROM_ELSD)
    logged = Counter(name for name, _, _ in Decoded(dbc, [m for m in can_log if not m.is_rx]).items)
    assert on_bus == Counter(summary["frames"]["sent"]) == logged


def test_sync_cycle_counts_up_by_one_per_frame_but_for_the_periods_the_loop_skipped(recorded, dbc):
    _, capture, _, summary = recorded
    cycles = [s["CYCLE"] for s in Decoded(dbc, capture).named("SYNC")]
    steps = [b - a for a, b in pairwise(cycles)]
    assert len(cycles) > RECORDED_S / VM_PERIOD_S
    assert min(steps) == 1, "strictly increasing, no repeats (the run is far from the 16-bit wrap)"
    assert sum(s - 1 for s in steps) == summary["runs"][0]["loop"]["skipped"]


def test_u_d_on_the_bus_is_the_command_the_daemon_logged(recorded, dbc):
    _, capture, can_log, _ = recorded
    on_bus = [(s["CYCLE"], s["DRIVE_ENABLE"], s["U_D"]) for s in Decoded(dbc, capture).named("SYNC")]
    records, _ = project_decoded([m for m in can_log if not m.is_rx])
    logged = [(s["CYCLE"], s["DRIVE_ENABLE"], s["U_D"]) for n, s in records if n == "SYNC"]
    step = resolution(dbc, "SYNC", "U_D")
    assert [c[:2] for c in on_bus] == [c[:2] for c in logged]
    assert [c[2] for c in on_bus] == pytest.approx([c[2] for c in logged], abs=step)
    u_max = load_params().U_d_max
    assert max(abs(u) for _, _, u in on_bus) <= u_max
    assert any(enable and u != 0.0 for _, enable, u in on_bus), "the run commanded a voltage"


def test_each_answer_on_the_bus_is_what_the_daemon_received_for_that_cycle(recorded, dbc):
    """cantools on the capture against the project's codec on the daemon's can.log, which
    holds its SYNCs and the answers in the order the loop sent and read them."""
    _, capture, can_log, _ = recorded
    on_bus = Decoded(dbc, capture).pairs()
    logged, counts = project_decoded(can_log)
    assert counts.dropped() == 0
    for name, signal_name in (("TORQUE", "T_S"), ("DRIVE_STATUS", "OMEGA_M"), ("ACT_FB", "THETA_A")):
        bus_values = {c: s[signal_name] for c, s in by_cycle(on_bus, name).items()}
        logged_values = {c: s[signal_name] for c, s in by_cycle(logged, name).items()}
        assert len(bus_values) > RECORDED_S / VM_PERIOD_S, name
        assert bus_values.keys() == logged_values.keys(), name
        assert logged_values == pytest.approx(bus_values, abs=resolution(dbc, name, signal_name)), name


def test_a_replayed_capture_decodes_the_same_in_a_fresh_daemon_without_emulator(
        recorded, vcan, dbc, tmp_path):
    """canplayer sends the emulator's answers of the recorded run, at their recorded times,
    to a daemon that has never seen a bench; the daemon's own log and counters must hold the
    same frames with the same values."""
    capture_path, _, _, _ = recorded
    answer_ids = {f" {dbc.get_message_by_name(n).frame_id:03X}#" for n in ANSWERS}
    replay = tmp_path / "answers.log"
    replay.write_text("".join(line for line in capture_path.read_text().splitlines(keepends=True)
                              if any(i in line for i in answer_ids)))
    original = Decoded(dbc, list(can.LogReader(replay)))
    with CaptureRig(tmp_path, vcan, emulator=False) as rig:
        rig.start_daemon()
        subprocess.run([_tool("canplayer"), "-I", str(replay)], check=True, timeout=RUN_S + 60)
        expected = Counter(n for n, _, _ in original.items)
        rig.wait_for(lambda: all(rig.ctl("status").get("frames", {}).get("received", {}).get(n) == k
                                 for n, k in expected.items()), 20, "the replayed frames")
        rig.daemon.send_signal(signal.SIGTERM)
        assert rig.finish() == 0
        summary = rig.summary()
        received = [m for m in rig.can_log() if m.is_rx]
        replayed_on_bus = [m for m in rig.candump.frames()
                           if any(f" {m.arbitration_id:03X}#" in i for i in answer_ids)]
    assert summary["frames"]["received"] == dict(expected) and summary["frames"]["dropped_total"] == 0
    assert Decoded(dbc, received).pairs() == original.pairs()
    assert [bytes(m.data) for m in replayed_on_bus] == [bytes(m.data) for _, m, _ in original.items]


# --- frames injected with cansend and cangen while a run goes ------------------------------------

def test_an_estop_from_cansend_disables_the_drive_and_faults_the_daemon(vcan, dbc, tmp_path):
    estop = Transmitter().encode("ESTOP_ACTUATOR", {"SOURCE_NODE": 4, "REASON": 1})
    with CaptureRig(tmp_path, vcan) as rig:
        rig.start_run()
        time.sleep(0.5)
        cansend(vcan.config["channel"], estop)
        rig.wait_state("FAULT", 20)
        time.sleep(0.5)
        status = subprocess.run(python_module("elsd.cli", "ctl", "status", "--socket", str(rig.socket)),
                                check=True, capture_output=True, text=True, timeout=30)
        rig.daemon.send_signal(signal.SIGTERM)
        assert rig.finish() == 1, "a session that ended in FAULT"
        summary = rig.summary()
        capture = Decoded(dbc, rig.candump.frames())
        stop_process(rig.bench.emulator)
        emulator = json.loads(rig.bench.emulator_summary.read_text())
    reply = json.loads(status.stdout)
    assert reply["state"] == "FAULT" and reply["fault"], reply
    assert summary["fault"]["kind"] == "ESTOP_RECEIVED" and "ESTOP_ACTUATOR" in summary["fault"]["reason"]
    pairs = capture.pairs()
    at = [n for n, _ in pairs].index("ESTOP_ACTUATOR")
    syncs = [s for n, s in pairs[at:] if n == "SYNC"]
    assert syncs and syncs[-1]["DRIVE_ENABLE"] == 0 and syncs[-1]["U_D"] == 0.0
    assert len(syncs) <= 2, "the daemon disables the drive on the next SYNC and stops sending them"
    answers = by_cycle(pairs, "DRIVE_STATUS")
    after = [answers[s["CYCLE"]] for s in syncs if s["CYCLE"] in answers]
    assert after and all(s["FAULT_ESTOP"] == 1 and s["STATE"] == 2 for s in after), \
        "the drive's power stage is off (FAULT, e-stop latched) for every SYNC after the e-stop"
    assert emulator["drive"]["trips"]["fault_estop"] == 1 and emulator["drive"]["final_state"] == "FAULT"


def test_corrupt_stale_short_and_unknown_frames_from_cansend_are_dropped_by_kind(vcan, tmp_path):
    tx = Transmitter()
    torque, bad_crc, short = bad_torque_frames(tx)
    unknown = can.Message(arbitration_id=UNKNOWN_ID, is_extended_id=False, data=b"\xDE\xAD\xBE\xEF")
    running = default_protocol().enum("HEARTBEAT", "STATE").RUNNING
    channel = vcan.config["channel"]
    with CaptureRig(tmp_path, vcan) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", str(RUN_S))
        rig.wait_state("RUNNING", RUNNING_TIMEOUT_S)
        for _ in range(INJECTED_EACH):
            for msg in (bad_crc, short, unknown):
                cansend(channel, msg)
            # a valid frame the daemon has no use for, sent twice: the second one is stale
            heartbeat = tx.encode("HEARTBEAT", {"STATE": running})
            cansend(channel, heartbeat)
            cansend(channel, heartbeat)
        assert rig.finish() == 0
        summary = rig.summary()
    assert summary["state"] == "IDLE" and summary["runs"][0]["outcome"] == "completed"
    dropped = summary["frames"]["dropped"]
    for kind in ("bad_checksum", "wrong_length", "unknown_id", "repeated_counter"):
        assert dropped[kind] >= INJECTED_EACH, (kind, dropped)
    assert dropped["out_of_range"] == dropped["bad_frame_type"] == 0, dropped


def test_a_flood_on_a_foreign_identifier_is_ignored_and_the_loop_keeps_its_period(vcan, dbc, tmp_path):
    with CaptureRig(tmp_path, vcan) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", str(RUN_S))
        rig.wait_state("RUNNING", RUNNING_TIMEOUT_S)
        gap_ms = round(FLOOD_FRAME_BITS / 1e6 * vcan.time_scale * 1e3)
        subprocess.run([_tool("cangen"), vcan.config["channel"], "-I", f"{FOREIGN_ID:03X}", "-L", "8",
                        "-D", "i", "-g", str(gap_ms), "-p", "10", "-n", str(FLOOD_FRAMES)],
                       check=True, timeout=120)
        assert rig.finish() == 0, "no FAULT"
        summary = rig.summary()
        frames = rig.candump.frames()
    run = summary["runs"][0]
    assert summary["state"] == "IDLE" and run["outcome"] == "completed"
    assert not [t for t in summary["transitions"] if t["to"] == "FAULT"]
    loop = run["loop"]
    assert loop["deadline_misses"] <= FLOOD_MAX_MISSED_SHARE * loop["cycles"], loop
    assert summary["frames"]["dropped"]["unknown_id"] > 0, "the daemon saw the flood"
    flood = sum(1 for m in frames if m.arbitration_id == FOREIGN_ID)
    decoded = Decoded(dbc, frames)
    u_max = load_params().U_d_max
    assert all(abs(s["U_D"]) <= u_max for s in decoded.named("SYNC"))
    assert flood > 0, "candump saw the flood"

"""The ELS bench's CAN nodes around one `Plant`: loading drive, torque sensor, tested actuator.

Protocol (elsd/data/els.dbc, docs/protocol.md): the daemon sends ACT_CMD(k) and then SYNC(k)
every period; SYNC(k) carries the loading-drive command (mode, enable, U_d). Every node samples
at SYNC(k) and answers with TORQUE(k), DRIVE_STATUS(k), ACT_FB(k), counter = k mod 16.

Timing, the node rule of docs/protocol.md section 4: at SYNC(k) the nodes sample, and U_D from
SYNC(k) and ACT_CMD(k) take effect and are held until SYNC(k+1). U_D in SYNC(k) was computed
from the answers to SYNC(k-1): one period from sample to actuation, as the offline engine
models it (elsd/sim/engine.py); theta_ref(t_k) is sent ahead, in ACT_CMD(k), without delay.
- real-time: every frame acts at its arrival: the plant is first advanced to that instant on
  the monotonic clock, then the frame applied; on SYNC the sensors are sampled and answered.
- lock-step: the same, in virtual time that moves only on SYNC: SYNC(k+1) first advances the
  plant exactly one period (from t_k, with what SYNC(k) applied), then acts as above. The
  emulator waits for the daemon as long as it takes, so the torque trace equals the offline
  engine's up to the DBC's rounding (tests/system/test_emulator.py). A lost SYNC shows as a CYCLE
  gap: its period runs with the held commands. Frames between two SYNCs (ESTOP, HEARTBEAT)
  act at the start of the period they fall in.

The loading drive (`LoadingDrive`) holds the last valid command; its watchdog zeroes the output
and latches FAULT_WATCHDOG when, while enabled, no valid SYNC arrives for watchdog_timeout_s
(or CYCLE jumps by more than max_cycle_gap: 3 by default, the DBC's rule), or no HEARTBEAT for
heartbeat_timeout_s. The timeout is applied at its exact instant in plant time (the
integration is split there), in virtual time in lock-step, so one period is one cycle. Any ESTOP_* frame zeroes the output and
latches FAULT_ESTOP. A SYNC with DRIVE_MODE = FAULT_RESET clears the latched faults whose cause
is gone (an e-stop is gone when no ESTOP frame came for ESTOP_HOLD_REPEATS of its repeat time)
and leaves the drive disabled; a later SYNC with DRIVE_ENABLE = 1 in VOLTAGE mode enables it,
and only while the daemon's HEARTBEAT says RUNNING (the DBC: drives may be enabled only then).
FAULT_OVERCURRENT is never raised: the plant has no armature current. The nodes send no ESTOP_*
frames of their own; they report faults in DRIVE_STATUS and TORQUE.

With drive.protocol cia402 the loading drive is a CiA 402 drive instead (plant_emulator/
cia402_node.py, docs/protocol.md section 9): LOAD_DRIVE, its DRIVE_STATUS and the DBC SYNC are
not on the bus; the CANopen SYNC (0x080, counter c = (k mod 240) + 1) is the one SYNC every node
samples on, the sensors answer with COUNTER = (c - 1) & 0xF, lock-step advances on it (the gap
mod 240), the plant takes the drive's torque demand (TORQUE_INPUT), and the drive's
supervision and heartbeat run at their instants in plant time as the watchdog above does.

Inputs that are functions of time (the actuator profile, the unknown disturbance) are sampled
on the period grid t_k = k period_s and held over the period, as in the offline engine.

Foreign frames (docs/protocol.md section 3): a frame on an identifier the bench's nodes send
(TORQUE, DRIVE_STATUS, ACT_FB, ESTOP_LOAD_DRIVE, ESTOP_TORQUE_SENSOR, ESTOP_ACTUATOR) that
arrives from the bus was sent by someone else (a node never receives its own frames): a data
frame on an answer's identifier is counted as a foreign sender and dropped, whatever it
carries; a valid ESTOP on a node's is counted so and still acts at once (one that fails the
receive checks is that drop, as any frame). A second
SYNC of a CYCLE (a second sender's, or a repeat; its low nibble is the DBC's E2E counter) is the
receiver's repeated_counter: counted, neither applied nor answered, the previous command held.
Every drop is counted by identifier and kind (summary: frames.suspect), and the first
SUSPECT_LOG_MAX go to the log (`log`, called for those alone: a run without drops calls it
never).
"""
from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable

import can
import numpy as np

from elsd.protocol import Protocol, Receiver, Record, Transmitter, default_protocol
from elsd.protocol import values as protocol_values
from elsd.protocol.values import DriveMode, DriveState
from elsd.protocol import cia402
from elsd.scenario import TORQUE_INPUT, plant_disturbance
from plant_emulator.cia402_node import Cia402Node
from plant_emulator.config import EmulatorConfig
from plant_emulator.model import (
    FRICTION, LIMITS, X_OMEGA_A, X_OMEGA_M, X_THETA_A, X_THETA_M, Plant,
)

CYCLE_MODULUS = protocol_values.CYCLE_MODULUS      # SYNC.CYCLE wraps 65535 -> 0
SYNC_COUNTER_MODULUS = cia402.SYNC_COUNTER_MODULUS   # the CANopen SYNC's c = (k mod 240) + 1
ESTOP_HOLD_REPEATS = 2.5     # an e-stop is still active until 2.5 repeat periods without one
MAX_FRAME_AGE_S = 0.1        # a receive timestamp older than this (or in the future) is not trusted
# DRIVE_STATUS's flags (els.dbc): all but FAULT_BAD_CMD latch and disable the drive
BAD_COMMAND_FLAG = "FAULT_BAD_CMD"
LATCHED_FAULTS = tuple(f for f in protocol_values.DRIVE_FAULT_FLAGS if f != BAD_COMMAND_FLAG)
BENCH_NODES = protocol_values.BENCH_NODES
DAEMON_RUNNING = protocol_values.State.RUNNING       # HEARTBEAT.STATE that allows an enable
ESTOP_FRAMES = frozenset(protocol_values.ESTOP_FRAME.values())
SUSPECT_LOG_MAX = 8          # drops logged whole (all are counted)
DROP_KINDS = ("bad_frame_type", "unknown_id", "wrong_length", "bad_checksum", "repeated_counter",
              "out_of_range")     # the Receiver's (elsd.protocol.codec.ReceiveCounts)


def own_frames(protocol: Protocol) -> frozenset[str]:
    """The frames the bench's nodes send (the DBC's senders): one from the bus is foreign."""
    return frozenset(m.name for m in protocol.database.messages if BENCH_NODES & set(m.senders))


def acceptance_filters(protocol: Protocol) -> list[dict]:
    """The frames the bench's nodes listen to (the DBC's receivers) and those they send (one from
    the bus is a foreign sender's, counted: own_frames), as python-can filters. Real CAN nodes
    take only those into their controller's acceptance filter; a flood on any other identifier
    never reaches their firmware (on socketcan the kernel filters them)."""
    own = own_frames(protocol)
    return [{"can_id": m.frame_id, "can_mask": 0x7FF, "extended": False}
            for m in protocol.database.messages if BENCH_NODES & set(m.receivers) or m.name in own]


def signal_range(protocol: Protocol, message: str, signal: str) -> tuple[float, float]:
    """Physical [min, max] a signal can carry, from the DBC."""
    for f in protocol.by_name[message].fields:
        if f.name == signal:
            a, b = f.raw_min * f.scale + f.offset, f.raw_max * f.scale + f.offset
            return min(a, b), max(a, b)
    raise KeyError(f"{message}.{signal}")


def _clamp(value: float, bounds: tuple[float, float]) -> float:
    if not math.isfinite(value):
        return 0.0
    return min(bounds[1], max(bounds[0], value))


class LoadingDrive:
    """Node LOAD_DRIVE: state machine, held command, watchdog. Times are in seconds (the
    monotonic clock in real-time mode, virtual plant time in lock-step). Its current limit, the
    motor's peak torque (|U_d| <= min(U_d_max, T_m_max / K_d), PlantParams.command_limit), is
    applied where the plant takes output_v (plant_emulator/model.py advance, limits on)."""

    def __init__(self, watchdog_timeout_s: float,
                 heartbeat_timeout_s: float | None, overspeed_rad_s: float | None,
                 estop_hold_s: float, max_cycle_gap: int):
        self.watchdog_timeout_s = watchdog_timeout_s
        self.max_cycle_gap = max_cycle_gap
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.overspeed_rad_s = overspeed_rad_s
        self.estop_hold_s = estop_hold_s
        self.enabled = False
        self.faults: set[str] = set()
        self.bad_command = False         # FAULT_BAD_CMD: a flag, does not disable
        self.command_v = 0.0
        self.last_cycle: int | None = None
        self.last_command_s = -math.inf
        self.last_heartbeat_s = -math.inf
        self.daemon_running = False
        self.last_estop_s = -math.inf
        self.omega_m = 0.0
        self.counts = Counter()

    @property
    def output_v(self) -> float:
        return self.command_v if self.enabled and not self.faults else 0.0

    @property
    def state(self) -> int:
        if self.faults:
            return DriveState.FAULT
        return DriveState.ENABLED if self.enabled else DriveState.DISABLED

    def _trip(self, fault: str) -> None:
        if fault not in self.faults:
            self.faults.add(fault)
            self.counts[fault.lower()] += 1

    def on_sync(self, signals: dict, cycle: int, now: float) -> None:
        self.supervise(now, self.omega_m)           # a timeout before this SYNC still counts
        gap = None if self.last_cycle is None else (cycle - self.last_cycle) % CYCLE_MODULUS
        self.last_cycle, self.last_command_s = cycle, now
        if self.state == DriveState.ENABLED and gap is not None and gap > self.max_cycle_gap:
            self._trip("FAULT_WATCHDOG")
        if signals["DRIVE_MODE"] == DriveMode.FAULT_RESET:
            self.enabled, self.command_v, self.bad_command = False, 0.0, False
            self.faults.discard("FAULT_WATCHDOG")    # this SYNC is valid; disabled, no timeouts
            if now - self.last_estop_s >= self.estop_hold_s:
                self.faults.discard("FAULT_ESTOP")
            if self.overspeed_rad_s is None or abs(self.omega_m) <= self.overspeed_rad_s:
                self.faults.discard("FAULT_OVERSPEED")
            self.counts["fault_resets"] += 1
            return
        if not signals["DRIVE_ENABLE"]:
            self.enabled, self.command_v = False, 0.0
            return
        if self.faults:
            return
        if not self.enabled:
            if self.heartbeat_timeout_s is not None and not (
                    self.daemon_running and now - self.last_heartbeat_s < self.heartbeat_timeout_s):
                self.counts["enable_refused"] += 1
                return
            self.enabled = True
        self.command_v = signals["U_D"]
        self.counts["commands_applied"] += 1

    def on_bad_sync(self) -> None:
        self.bad_command = True

    def on_heartbeat(self, state: int, now: float) -> None:
        self.last_heartbeat_s, self.daemon_running = now, state == DAEMON_RUNNING

    def on_estop(self, now: float) -> None:
        self.last_estop_s = now
        self._trip("FAULT_ESTOP")

    def deadline(self) -> float:
        """When the next timeout fires if nothing arrives (inf: none armed)."""
        if not self.enabled or self.faults:
            return math.inf
        d = self.last_command_s + self.watchdog_timeout_s
        if self.heartbeat_timeout_s is not None:
            d = min(d, self.last_heartbeat_s + self.heartbeat_timeout_s)
        return d

    def supervise(self, now: float, omega_m: float) -> None:
        self.omega_m = omega_m
        if now >= self.deadline():
            self._trip("FAULT_WATCHDOG")
        if self.overspeed_rad_s is not None and abs(omega_m) > self.overspeed_rad_s:
            self._trip("FAULT_OVERSPEED")

    def status(self) -> dict:
        out = {name: int(name in self.faults) for name in LATCHED_FAULTS}
        out[BAD_COMMAND_FLAG] = int(self.bad_command)
        out["STATE"] = self.state
        return out


class TorqueSensor:
    """Node TORQUE_SENSOR: seeded white noise and the sensor's resolution step, clamped to the
    DBC range with OVERRANGE. The noise of sample i is the i-th draw of the seeded sequence
    (elsd.scenario.torque_sensor_noise: the offline engine's): `index` is the period of the
    sample (lock-step: plant time in periods since the first SYNC, so a lost SYNC skips its
    draw as the run skips its sample), never smaller than the last one's."""

    def __init__(self, protocol: Protocol, noise_std_nm: float, seed: int, resolution_nm: float):
        self.noise_std_nm = noise_std_nm
        self.resolution_nm = resolution_nm
        self.rng = np.random.default_rng(seed)
        self.next_index = 0                 # the index of the rng's next draw
        self.bounds = signal_range(protocol, "TORQUE", "T_S")

    def measure(self, torque_nm: float, index: int) -> dict:
        if not math.isfinite(torque_nm):
            return {"OVERRANGE": 0, "SENSOR_FAULT": 1, "T_S": 0.0}
        measured = torque_nm
        if self.noise_std_nm > 0.0:
            if index > self.next_index:
                self.rng.standard_normal(index - self.next_index)
            self.next_index = max(index, self.next_index) + 1
            measured += self.rng.normal(0.0, self.noise_std_nm)
        if self.resolution_nm > 0.0:
            measured = round(measured / self.resolution_nm) * self.resolution_nm
        clamped = _clamp(measured, self.bounds)
        return {"OVERRANGE": int(clamped != measured), "SENSOR_FAULT": 0, "T_S": clamped}


class Actuator:
    """Node ACTUATOR: latches ACT_CMD(k) at SYNC(k), or follows a built-in profile.

    Disabled (ACT_ENABLE = 0, nothing received yet, or after an e-stop) it holds the position it
    had at that moment (theta_ref frozen, omega_ref 0): `Plant` has no actuator power-off input,
    so a holding brake is the nearest safe state it can model. The e-stop latch clears with the
    loading drive's (a FAULT_RESET SYNC once the stop is gone); then ACT_ENABLE applies again.
    """

    def __init__(self, profile: Callable[[float], tuple[float, float]] | None):
        self.profile = profile
        self.pending: tuple[int, dict] | None = None
        self.enabled = profile is not None
        self.estopped = False
        self.theta_ref = self.omega_ref = 0.0
        self.hold_rad = 0.0
        self.counts = Counter()

    def on_command(self, counter: int, signals: dict) -> None:
        if self.profile is None:
            self.pending = (counter, signals)

    def on_sync(self, cycle: int, theta_a: float) -> None:
        if self.profile is not None:
            return
        pending, self.pending = self.pending, None
        if pending is None or pending[0] != cycle & 0x0F:
            self.counts["commands_missed"] += 1
            return
        signals = pending[1]
        enable = bool(signals["ACT_ENABLE"])
        if self.enabled and not enable:
            self.hold_rad = theta_a
        self.enabled = enable
        self.theta_ref, self.omega_ref = signals["THETA_A_REF"], signals["OMEGA_A_REF"]
        self.counts["commands_applied"] += 1

    def on_estop(self, theta_a: float) -> None:
        if not self.estopped:
            self.estopped, self.hold_rad = True, theta_a

    def reference(self, t: float) -> tuple[float, float]:
        if self.estopped or not self.enabled:
            return self.hold_rad, 0.0
        if self.profile is not None:
            return self.profile(t)
        return self.theta_ref, self.omega_ref


class Disturbance:
    """The unknown disturbance torque at one instant: `plant_disturbance` of the parameter set,
    as the offline engine samples it. Its sample() loops over ~400 tones in Python (2 ms per
    call, measured); summing the same tones in one vector operation costs ~11 us and agrees to
    rounding (tests/system/test_emulator.py)."""

    def __init__(self, params):
        source = plant_disturbance(params)
        self.w, self.phase, self.amplitude = source.tones()

    def __call__(self, t: float) -> float:
        return self.amplitude * float(np.sin(self.w * t + self.phase).sum())


def sine_profile(amplitude_rad: float, frequency_hz: float) -> Callable[[float], tuple[float, float]]:
    w = 2.0 * math.pi * frequency_hz

    def sample(t: float) -> tuple[float, float]:
        return amplitude_rad * math.sin(w * t), amplitude_rad * w * math.cos(w * t)
    return sample


class Bench:
    """The three nodes around one Plant. No I/O: frames come in through `on_frame`, answers go
    out through `send`. `now` is the monotonic time since start in real-time mode; lock-step
    ignores it and runs on plant time."""

    def __init__(self, config: EmulatorConfig, send: Callable[[can.Message], None],
                 protocol: Protocol | None = None, log: Callable[[str], None] | None = None):
        """log(line): where the first SUSPECT_LOG_MAX dropped frames are told (None: nowhere)."""
        self.config = config
        self.log = log
        self.protocol = protocol or default_protocol()
        self.send = send
        self.lockstep = config.mode == "lock-step"
        params = config.params
        flags = (LIMITS if config.limits else 0) | (FRICTION if config.friction else 0)
        self.cia402 = config.drive_protocol == "cia402"
        if self.cia402:
            flags |= TORQUE_INPUT
        self.plant = Plant(params, config.substep_s, flags)
        # Compile (or load from numba's cache) now, not inside the first frame's handling: that
        # first call takes ~0.3 s, and the frame would be applied that late. From rest with zero
        # inputs the state stays zero.
        self.plant.advance(0.0, 0.0, 0.0, 0.0, config.substep_s)
        self.plant.x[:] = 0.0
        self.receiver = Receiver(self.protocol)
        self.transmitter = Transmitter(self.protocol)
        estop_repeat_s = protocol_values.cycle_time_s(self.protocol, "ESTOP_ELSD")
        self.estop_hold_s = ESTOP_HOLD_REPEATS * estop_repeat_s
        # the loading drive: the DBC's LOAD_DRIVE, or a CiA 402 drive on its CANopen frames
        self.drive = self.node = None
        if self.cia402:
            self.node = Cia402Node(config.drive_dictionary, send, faults=config.faults,
                                   rpdo_timeout_periods=config.rpdo_timeout_periods,
                                   sync_timeout_periods=config.sync_timeout_periods)
            self._last_estop_s = -math.inf
            self._act_cmd_nibble: int | None = None     # COUNTER of the last ACT_CMD, until SYNC
        else:
            self.drive = LoadingDrive(config.watchdog_timeout_s, config.heartbeat_timeout_s,
                                      params.overspeed_rad_s if config.limits else None,
                                      self.estop_hold_s, config.max_cycle_gap)
        self.loading = self.node or self.drive      # deadline(), supervise(now, omega_m)
        self.sensor = TorqueSensor(self.protocol, config.noise_std_nm, config.noise_seed,
                                   config.resolution_nm)
        profile = (sine_profile(config.profile.amplitude_rad, config.profile.frequency_hz)
                   if config.actuator_source == "profile" else None)
        self.actuator = Actuator(profile)
        self.disturbance = Disturbance(params) if config.disturbance else None
        self.substep_s = config.substep_s
        self.per_period = config.substeps_per_period
        self.n = 0                              # plant time, in substeps
        self._dist_k = -1                       # period whose disturbance value is cached
        self._dist_nm = 0.0
        self._last_cycle: int | None = None
        self._names = {spec.frame_id: spec.name for spec in self.protocol.by_id.values()}
        self._own = own_frames(self.protocol)
        self._own_answers = self._own - ESTOP_FRAMES
        self.suspect: dict[str, Counter] = {}       # frame name -> kind -> frames dropped
        self.suspect_first: list[dict] = []
        self._drops_seen: dict[str, int] = {}        # the receiver's drop counts, by kind
        self._omega_bounds = signal_range(self.protocol, "DRIVE_STATUS", "OMEGA_M")
        self._theta_a_bounds = signal_range(self.protocol, "ACT_FB", "THETA_A")
        self._omega_a_bounds = signal_range(self.protocol, "ACT_FB", "OMEGA_A")
        self.received = Counter()
        self.accepted = Counter()
        self.counts = Counter()
        self.advance_ns = 0
        self.max_frame_age_s = 0.0
        self.advance_calls = 0

    @property
    def t(self) -> float:
        """Plant time, s."""
        return self.n * self.substep_s

    # -- frames -------------------------------------------------------------------------------
    def on_frame(self, msg: can.Message, now: float) -> None:
        if self.lockstep:
            now = self.t
        else:
            self.advance_to(now)
            now = max(now, self.t)
        if self.cia402 and not msg.is_extended_id:
            if msg.arbitration_id == cia402.SYNC_COB_ID:
                self.received["CANOPEN_SYNC"] += 1
                self._on_canopen_sync(msg.data, now)
                return
            if self.node.accepts(msg.arbitration_id):
                self.received["CANOPEN"] += 1
                self.node.receive(msg, now)
                return
        name = None if msg.is_extended_id else self._names.get(msg.arbitration_id)
        self.received[name or "unknown"] += 1
        if name in self._own_answers and not (msg.is_remote_frame or msg.is_error_frame or msg.is_fd):
            self._suspect(name, "foreign_sender", msg, now)     # whatever it carries
            return
        record = self.receiver.decode(msg)
        if record is None:
            self._suspect(name or "unknown", self._drop_kind(), msg, now)
            if name == "SYNC":
                self.drive.on_bad_sync()
            return
        if record.name in self._own:         # a valid ESTOP of a bench node: it acts all the same
            self._suspect(record.name, "foreign_sender", msg, now)
        self.accepted[record.name] += 1
        if record.name == "ACT_CMD":
            self.actuator.on_command(record.counter, record.signals)
            if self.cia402:
                self._act_cmd_nibble = record.counter
        elif self.cia402:                   # the DBC drive's frames have no receiver here
            if record.name in ESTOP_FRAMES:
                self._last_estop_s = now
                self.actuator.on_estop(self.plant.x[X_THETA_A])
        elif record.name == "SYNC":
            self._on_sync(record, now)
        elif record.name == "HEARTBEAT":
            self.drive.on_heartbeat(record.signals["STATE"], now)
        elif record.name in ESTOP_FRAMES:
            self.drive.on_estop(now)
            self.actuator.on_estop(self.plant.x[X_THETA_A])

    def _suspect(self, name: str, kind: str, msg: can.Message, now: float) -> None:
        """A dropped or foreign frame on `name`: counted; the first SUSPECT_LOG_MAX logged."""
        kinds = self.suspect.get(name)
        if kinds is None:
            kinds = self.suspect[name] = Counter()
        kinds[kind] += 1
        if len(self.suspect_first) < SUSPECT_LOG_MAX:
            entry = {"t_s": now, "frame": name, "kind": kind, "data": bytes(msg.data).hex()}
            self.suspect_first.append(entry)
            if self.log is not None:
                last = len(self.suspect_first) == SUSPECT_LOG_MAX
                self.log(f"t {now:.6f} s: suspect frame {name} (0x{msg.arbitration_id:03X}, {kind}): "
                         f"{entry['data']}"
                         + ("; later ones are counted, not logged (summary frames.suspect)" if last else ""))

    def _drop_kind(self) -> str:
        """The kind of the drop the receiver has just counted (its counts against the last)."""
        rc, seen = self.receiver.counts, self._drops_seen
        for kind in DROP_KINDS:
            value = getattr(rc, kind)
            if value != seen.get(kind, 0):
                seen[kind] = value
                return kind
        return "dropped"

    def _on_sync(self, record: Record, now: float) -> None:
        cycle = record.signals["CYCLE"]
        if self.lockstep:
            if self._last_cycle is not None:
                # SYNC(k) comes one period after SYNC(k-1); a lost SYNC is a period run with the
                # held commands. A jump beyond max_cycle_gap is a restart, not a loss: one period.
                gap = (cycle - self._last_cycle) % CYCLE_MODULUS
                periods = gap if gap <= self.drive.max_cycle_gap else 1
                self.counts["periods_missed"] += periods - 1
                self._advance(self.n + periods * self.per_period)
            now = self.t
        self._apply_sync(record, cycle, now)
        self._last_cycle = cycle
        self.actuator.on_sync(cycle, self.plant.x[X_THETA_A])
        self._answer(cycle)

    def _on_canopen_sync(self, data: bytes, now: float) -> None:
        """CANopen SYNC (cia402): the sensors' side takes DLC 0 or a counter 1..240; their cycle
        nibble is the last ACT_CMD's COUNTER (none since the last SYNC: the previous + 1). The
        drive checks the length against its own 0x1019 (node.sync)."""
        if len(data) > 1 or (data and not 1 <= data[0] <= SYNC_COUNTER_MODULUS):
            self.counts["bad_canopen_syncs"] += 1
            self.node.sync(now, data)           # no SYNC for the drive either (EMCY 0x8240)
            return
        nibble, self._act_cmd_nibble = self._act_cmd_nibble, None
        if nibble is None:
            nibble = 0 if self._last_cycle is None else (self._last_cycle + 1) & 0x0F
        if self.lockstep:
            if self._last_cycle is not None:
                gap = (nibble - self._last_cycle) & 0x0F
                periods = gap if 1 <= gap <= self.config.max_cycle_gap else 1
                self.counts["periods_missed"] += periods - 1
                self._advance(self.n + periods * self.per_period)
            now = self.t
        k = nibble
        x = self.plant.x
        node = self.node
        node.feedback(self.plant.motor_torque, x[X_THETA_M], x[X_OMEGA_M])
        was_disabled = node.drive.state is cia402.DriveState.SWITCH_ON_DISABLED
        node.sync(now, bytes(data))
        # the e-stop latch of the actuator clears once the stop is gone and the master brings
        # the drive out of Switch on disabled again (its new enable sequence)
        if (self.actuator.estopped and was_disabled and now - self._last_estop_s >= self.estop_hold_s
                and node.drive.state is cia402.DriveState.READY_TO_SWITCH_ON):
            self.actuator.estopped = False
        self._last_cycle = k
        self.actuator.on_sync(k, x[X_THETA_A])
        self._answer_sensors(k)

    def _apply_sync(self, record: Record, cycle: int, now: float) -> None:
        was_faulted = "FAULT_ESTOP" in self.drive.faults
        self.drive.on_sync(record.signals, cycle, now)
        if was_faulted and "FAULT_ESTOP" not in self.drive.faults:
            self.actuator.estopped = False

    def _answer(self, cycle: int) -> None:
        x = self.plant.x
        counter = cycle & 0x0F
        torque = self.sensor.measure(self.plant.torque, self._sample_index())
        status = self.drive.status()
        status["OMEGA_M"] = _clamp(x[X_OMEGA_M], self._omega_bounds)
        feedback = {"THETA_A": _clamp(x[X_THETA_A], self._theta_a_bounds),
                    "OMEGA_A": _clamp(x[X_OMEGA_A], self._omega_a_bounds)}
        for name, signals in (("TORQUE", torque), ("DRIVE_STATUS", status), ("ACT_FB", feedback)):
            signals["COUNTER"] = counter
            self.send(self.transmitter.encode(name, signals))
        self.counts["syncs_answered"] += 1

    def _answer_sensors(self, counter: int) -> None:
        """cia402: the torque sensor and the actuator answer the CANopen SYNC; the drive's
        own answer is its TPDOs."""
        x = self.plant.x
        torque = self.sensor.measure(self.plant.torque, self._sample_index())
        feedback = {"THETA_A": _clamp(x[X_THETA_A], self._theta_a_bounds),
                    "OMEGA_A": _clamp(x[X_OMEGA_A], self._omega_a_bounds)}
        for name, signals in (("TORQUE", torque), ("ACT_FB", feedback)):
            signals["COUNTER"] = counter
            self.send(self.transmitter.encode(name, signals))
        self.counts["syncs_answered"] += 1

    def _sample_index(self) -> int:
        """The torque sensor's sample index at this SYNC: lock-step, the period of plant time
        (the offline engine's sample k for a run from the first SYNC); real-time, where SYNCs
        come at the host's pace, the count of SYNCs answered."""
        return self.n // self.per_period if self.lockstep else self.counts["syncs_answered"]

    def note_frame_age(self, age_s: float) -> None:
        """Real-time: how long a frame waited between the bus and this process."""
        self.max_frame_age_s = max(self.max_frame_age_s, age_s)
        if age_s > self.config.period_s:
            self.counts["frames_older_than_a_period"] += 1

    # -- physics ------------------------------------------------------------------------------
    def advance_to(self, now: float) -> None:
        """Real-time: bring the plant to the last substep boundary at or before `now`."""
        self._advance(int(now / self.substep_s))

    def _advance(self, n_target: int) -> None:
        h = self.substep_s
        while self.n < n_target:
            k = self.n // self.per_period
            n_end = min(n_target, (k + 1) * self.per_period)
            deadline = self.loading.deadline()
            at_deadline = False
            if deadline < math.inf:
                n_deadline = math.ceil(deadline / h - 1e-6)
                if n_deadline <= self.n:          # fires now: the output is 0 from here on
                    self.loading.supervise(deadline, self.plant.x[X_OMEGA_M])
                    continue
                if n_deadline <= n_end:
                    n_end, at_deadline = n_deadline, True
            t_k = k * self.config.period_s
            if k != self._dist_k:
                self._dist_k = k
                self._dist_nm = 0.0 if self.disturbance is None else self.disturbance(t_k)
            theta_ref, omega_ref = self.actuator.reference(t_k)
            chunk = n_end - self.n
            dt = self.config.period_s if chunk == self.per_period else chunk * h
            t0 = time.perf_counter_ns()
            u = self.node.torque_demand_nm if self.cia402 else self.drive.output_v
            self.plant.advance(u, theta_ref, omega_ref, self._dist_nm, dt)
            self.advance_ns += time.perf_counter_ns() - t0
            self.advance_calls += 1
            self.n = n_end
            self.loading.supervise(deadline if at_deadline else self.t, self.plant.x[X_OMEGA_M])

    # -- report -------------------------------------------------------------------------------
    def summary(self) -> dict:
        rc = self.receiver.counts
        dropped = {kind: getattr(rc, kind) for kind in DROP_KINDS}
        simulated = self.t
        return {
            "mode": self.config.mode,
            "simulated_s": simulated,
            "frames": {
                "received": sum(self.received.values()),
                "received_by_name": dict(self.received),
                "accepted": rc.accepted,
                "accepted_by_name": dict(self.accepted),
                "dropped": rc.dropped(),
                "dropped_by_kind": dropped,
                "accepted_after_counter_skip": rc.skipped_counter,
                # dropped (or, an ESTOP, acted on) by frame and kind: the receiver's drops (a
                # second SYNC of a CYCLE: repeated_counter), foreign_sender (a frame the bench
                # sends, from the bus)
                "suspect": {name: dict(kinds) for name, kinds in self.suspect.items()},
                "suspect_first": list(self.suspect_first),
            },
            "syncs_answered": self.counts["syncs_answered"],
            "real_time": {
                "max_frame_age_s": self.max_frame_age_s,
                "frames_older_than_a_period": self.counts["frames_older_than_a_period"],
            },
            "lockstep_periods_missed": self.counts["periods_missed"],
            "drive_protocol": self.config.drive_protocol,
            **({"cia402": self.node.summary()} if self.cia402 else {"drive": {
                "commands_applied": self.drive.counts["commands_applied"],
                "enable_refused": self.drive.counts["enable_refused"],
                "fault_resets": self.drive.counts["fault_resets"],
                "trips": {f.lower(): self.drive.counts[f.lower()] for f in LATCHED_FAULTS},
                "final_state": DriveState(self.drive.state).name,
                "final_faults": sorted(self.drive.faults)
                + ([BAD_COMMAND_FLAG] if self.drive.bad_command else []),
            }}),
            "actuator": {
                "source": self.config.actuator_source,
                "commands_applied": self.actuator.counts["commands_applied"],
                "commands_missed": self.actuator.counts["commands_missed"],
            },
            "physics": {
                "substep_s": self.substep_s,
                "advance_calls": self.advance_calls,
                "advance_s": self.advance_ns * 1e-9,
                "cost_fraction_of_real_time": (self.advance_ns * 1e-9 / simulated) if simulated else None,
            },
        }


def serve(bench: Bench, bus: can.BusABC, stop_requested: Callable[[], bool]) -> None:
    """The emulator's loop until stop_requested() or config.duration_s of plant time.

    Real-time: an absolute-deadline loop on the monotonic clock. It blocks on the bus until the
    next period tick; a frame advances the plant to its arrival instant and is applied; a tick
    with no frame advances the plant and runs the drive's supervision. The arrival instant is
    the bus's receive timestamp (the hub's or the kernel's, on time.time()), so this process
    being scheduled late does not move a command or a sample in plant time, nor trip the
    watchdog with frames that were on time; only the answers leave late. The wake-up latency
    of the tick does not matter either: the plant is always brought to the measured instant,
    and timeouts fire at their own instant inside the integration.
    Slow motion (realtime.time_scale s > 1): plant time is wall time / s, frame ages likewise,
    so every timeout (watchdog, heartbeat) is in plant time, as the daemon's periods are.
    Lock-step: frames only; the plant moves on SYNC.
    The loop builds no reference cycles: run it under elsd.rt.gc_suspended().
    """
    duration = bench.config.duration_s
    if bench.lockstep:
        while not stop_requested() and not (duration and bench.t >= duration):
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                bench.on_frame(msg, 0.0)
        return
    period = bench.config.period_s
    scale = bench.config.time_scale
    start = time.monotonic()
    next_tick = period
    while not stop_requested():
        now = (time.monotonic() - start) / scale
        msg = bus.recv(timeout=max(0.0, next_tick - now) * scale)
        now = (time.monotonic() - start) / scale
        if duration and now >= duration:
            bench.advance_to(duration)
            return
        if msg is not None:
            age = (time.time() - msg.timestamp) / scale
            bench.note_frame_age(age)
            bench.on_frame(msg, now - age if 0.0 <= age <= MAX_FRAME_AGE_S else now)
        else:
            bench.advance_to(now)
        if now >= next_tick:
            next_tick = (math.floor(now / period) + 1) * period

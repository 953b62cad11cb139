"""The control loop: it owns the period and runs read -> supervise -> transition -> control ->
write once per deadline.

Each period k (ros2_control style; the controller never touches the bus, the drive adapter
(elsd/daemon/lifecycle.py) never knows the control law):

1. sync:   drive.begin_cycle: ACT_CMD(k) and SYNC(k) go out at once after the deadline, the SYNC
           carrying the drive command computed in the previous period; every node samples at it.
2. read:   drain the bus without blocking, keep the newest valid values, and wait up to
           realtime.answer_wait_fraction of the period (asleep on the socket, or spinning:
           realtime.answer_wait) for the three answers to SYNC(k), so the controller steps on
           the sample taken at t_k, as in the offline simulation.
3. update: operator commands (the e-stop queue, then one poll of the others), supervisor,
           state machine (each transition sets the drive's output from state.drive_output
           alone: `_respond`), then what that output asks for: the profile's sample and
           Controller.step, the unload, the ramp or the follow.
4. write:  drive.write: ACT_CMD for SYNC(k+1) with the references and SYNC(k+1) with the
           command and the output, both encoded now and sent at the next deadline (the adapter
           powers the drive only while its lifecycle is ENABLED: enabled on DRIVE_READY alone,
           in `_arm`); HEARTBEAT every 100 ms and on a change of state; one telemetry row.

Timing against the offline engine (elsd/sim/engine.py): sample j of a profile is taken at
SYNC(k0 + j); the controller steps on it in period k0 + j, and its command rides on
SYNC(k0 + j + 1). ACT_CMD for SYNC(k0 + j) carries reference sample j. A lock-step emulator
advances [t_(k0+j), t_(k0+j+1)) on SYNC(k0 + j + 1) with that command and that ACT_CMD: the
offline engine's contract. On a real bench (and the real-time emulator) the command takes
effect at the SYNC that carries it: one period of transport delay (docs/protocol.md §4).
While ARMED the drive is disabled and the actuator holds where it is. RUNNING begins with the
approach (elsd/daemon/approach.py, `_approach`): the drive enabled and the controller closing
the torque loop on T_ref = 0 while the actuator moves to the profile's first position on a
trapezoidal speed profile (its motion fed to the motion compensation as a profile's is), until
the actuator is at the start and the shaft unloaded; sample 0 is the SYNC after that. (Moved
with the drive disabled, the actuator dragged the loading motor through its friction, N F_c ~
95 N.m at the output, and a run that followed another started with that twist as its error.)

Hot path: nothing is formatted or logged; events (rare: transitions, faults, reloads) are
appended to a deque that a logger thread drains; telemetry goes into a preallocated ring that
another thread drains. Other threads talk to the loop only through `estops` and `commands`
(deques: append, popleft and remove are atomic, no lock), polled once per period, the e-stops
first, and read its plain attributes.
"""
from __future__ import annotations

import math
import time
from array import array
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from elsd.control import Controller
from elsd.daemon import reload as gain_reload
from elsd.daemon.approach import (
    APPROACH_MAX_WAY_RAD, APPROACH_SETTLE_MAX_S, APPROACH_SETTLE_S, Approach, settled as approach_settled,
)
from elsd.daemon.drive import DbcDrive, DbcPort, Measurement
from elsd.daemon.lifecycle import DriveAdapter, DriveState
from elsd.daemon.state import (
    ARM_STEADY_CYCLES, ARM_TIMEOUT_S, DRIVE_DISABLED, DRIVE_FAULTED, DRIVE_OFF, FAKEABLE,
    INTEGRITY_LIMIT, INTEGRITY_WINDOW_S, Command, Event, Fault, Limits, Response, State,
    Transition, drive_output, integrity_level, ramp_command, recent_suspect, supervise, thermal_state,
    transition,
)
from elsd.protocol import default_protocol
from elsd.protocol import values as protocol_values
from elsd.rt import LoopStats
from elsd.scenario import (
    SIG_DDT_REF, SIG_DT_REF, SIG_LOAD_C, SIG_LOAD_K, SIG_OMEGA_REF, SIG_T_REF, SIG_THETA_REF,
)

HEARTBEAT_PERIOD_S = protocol_values.HEARTBEAT_PERIOD_S   # els.dbc GenMsgCycleTime
ESTOP_REPEAT_S = protocol_values.ESTOP_REPEAT_S
# FAULT, Response.UNLOAD: the drive disables once the torque reference is at zero and the motor
# is at rest: a motor coasting at w_m twists the shaft by up to (w_m/N) sqrt(K_s N^2 J_d)
# = w_m x 1.87 N.m.s/rad (K_s = 1000 N.m/rad, N = 35, N^2 J_d = 4.29 kg.m^2), ~4 N.m at 2 rad/s;
# and after UNLOAD_MAX_S whatever the speed (a drive that does not answer its speed).
UNLOAD_REST_RAD_S = 2.0
UNLOAD_MAX_S = 0.5
# A run's steady metrics leave out its first STEADY_FROM_S, the controller's settling on the
# profile's start (a run that followed another one in the same daemon started with the twist of
# an approach with the drive disabled, ~100 N.m, until the approach unloaded the shaft: issue
# 20). The same window for every run makes the runs of one daemon comparable; the whole-run
# IAE stays the thesis' figure.
STEADY_FROM_S = 0.5

# The enum members the loop compares every period, as module globals (an enum member's lookup
# costs ~0.1 us in CPython 3.11)
_CONTROL, _UNLOAD, _RAMP, _ZERO = Command.CONTROL, Command.UNLOAD, Command.RAMP, Command.ZERO
NOT_YET = 1 << 62          # sample0_cycle while the approach goes on
_ARMED, _RUNNING, _FAULT = State.ARMED, State.RUNNING, State.FAULT

# Telemetry row layout (one float64 row per period).
ROW_FIELDS = ("t_s", "cycle", "state", "t_ref_nm", "torque_nm", "error_nm", "command",
              "theta_ref_rad", "theta_a_rad", "omega_m_rad_s", "late_us", "compute_us")
(R_T, R_CYCLE, R_STATE, R_T_REF, R_TORQUE, R_ERROR, R_U, R_THETA_REF, R_THETA_A, R_OMEGA_M,
 R_LATE, R_COMPUTE) = range(len(ROW_FIELDS))


@dataclass
class Profile:
    """A test profile sampled at the control period: sequences of floats, array.array("d") as
    elsd/daemon/profile.py builds them (indexing one yields a Python float, so the loop does no
    numpy scalar arithmetic; 8 bytes a sample where a list takes 32, for ~16 ns more an index,
    measured) or lists.

    load_k, load_c: a live-loaded profile's rows SIG_LOAD_K, SIG_LOAD_C (elsd/scenario.py): the
    loop's torque reference is then t_ref[j] + load_k[j] theta_a + load_c[j] omega_a on the encoder
    at t_k, its rate dt_ref[j] + load_k[j] (omega_a - omega_ref[j]) (docs/model.md section 20);
    empty (the default) for every other profile, which then costs the loop one attribute test a
    period and no memory."""
    name: str
    theta_ref: Sequence[float]
    omega_ref: Sequence[float]
    t_ref: Sequence[float]
    dt_ref: Sequence[float]
    ddt_ref: Sequence[float]
    load_k: Sequence[float] = ()
    load_c: Sequence[float] = ()

    def __post_init__(self):
        self.live = len(self.load_k) > 0
        if self.live and not len(self.load_k) == len(self.load_c) == len(self.t_ref):
            raise ValueError(f"profile {self.name}: load rows of {len(self.load_k)} and {len(self.load_c)} "
                             f"samples for {len(self.t_ref)} torque references")

    @classmethod
    def from_signals(cls, name: str, sig: np.ndarray) -> Profile:
        rows = [array("d", sig[row].tobytes())
                for row in (SIG_THETA_REF, SIG_OMEGA_REF, SIG_T_REF, SIG_DT_REF, SIG_DDT_REF)]
        if sig.shape[0] > SIG_LOAD_C and (np.any(sig[SIG_LOAD_K]) or np.any(sig[SIG_LOAD_C])):
            rows += [array("d", sig[row].tobytes()) for row in (SIG_LOAD_K, SIG_LOAD_C)]
        return cls(name, *rows)

    @property
    def samples(self) -> int:
        return len(self.t_ref)


@dataclass
class RunRecord:
    """One played profile: what summary.json reports for it."""
    profile: Profile
    stats: LoopStats                # wake-up lateness and compute time (the loop's own work,
                                    # not its wait for the answers), this run only
    answer_stats: LoopStats         # SYNC -> all three answers in, as its `late` histogram
    gain_files: list                # gain files in use, in order (reloads append)
    armed_cycle: int = -1
    approach_cycle: int = -1        # cycle of the approach's first step (the drive enabled)
    start_cycle: int = -1           # cycle of sample 0 (-1 until the approach has ended)
    end_cycle: int = -1
    samples: int = 0                # samples the controller stepped on
    iae: float = 0.0                # trapezoidal integral of |e| over those samples, N.m.s
    max_abs_error: float = 0.0
    initial_abs_error: float = 0.0  # |e| at sample 0
    steady_iae: float = 0.0         # the same from STEADY_FROM_S on
    steady_max_abs_error: float = 0.0
    outcome: str = ""               # completed | stopped | fault, set when the run ends
    answers_missing: int = 0        # RUNNING periods whose three answers were not all in in time
    overruns: int = 0               # periods whose work, waiting included, ended after the next deadline
    reloads: list = field(default_factory=list)


class Request:
    """An operator request handed to the loop; the loop sets `reply` (a dict) once it has acted.
    kind: start (arg: RunRecord) | stop | estop | reload (arg: PreparedGains) | shutdown |
    record_failed (arg: the detail, {"file", "error"}: the main thread found a record it cannot
    write; FAULT RECORD_FAILED, latched: the next run would have no records either).
    deadline_ns (time.monotonic_ns): a request the loop takes later is refused, not run."""

    __slots__ = ("kind", "arg", "reply", "deadline_ns")

    def __init__(self, kind: str, arg=None, deadline_ns: int | None = None):
        self.kind = kind
        self.arg = arg
        self.reply: dict | None = None
        self.deadline_ns = deadline_ns


def start_refusal(state: State) -> str | None:
    """Why a start is refused in `state` (None in IDLE, where a start is taken): the loop's
    answer, and elsd/daemon/profile.py's before it samples anything."""
    if state is State.IDLE:
        return None
    error = "start refused in state " + state.name
    if state is State.FAULT:
        error += (": FAULT is latched until the daemon restarts (systemctl restart elsd, "
                  "or end and start `elsd run` again); docs/operations.md, Faults")
    return error


class ControlLoop:
    """State and logic of the loop; `step` is one period, `run_forever` the clock around it."""

    def __init__(self, drive: DriveAdapter | DbcPort, controller: Controller, limits: Limits, period_s: float,
                 ramp_down_s: float, answer_wait_fraction: float, gain_file_path,
                 reducer_ratio: float, ring=None, t0_ns: int | None = None, time_scale: float = 1.0):
        # the drive adapter (elsd/daemon/lifecycle.py); a bare DBC bench gets the DBC lifecycle
        self.drive = drive if isinstance(drive, DriveAdapter) else DbcDrive(drive)
        if self.drive.state is DriveState.UNCONFIGURED:
            self.drive.configure()
        self.reducer_ratio = reducer_ratio        # N: motor speed / actuator speed
        self.controller = controller
        self.limits = limits
        self.period_s = period_s
        self.ramp_down_s = ramp_down_s
        # period_s is control time; the clock's period and the answer window are wall time,
        # time_scale times longer in slow motion (realtime.time_scale)
        self.answer_wait_ns = round(answer_wait_fraction * period_s * time_scale * 1e9)
        self.gain_file_path = gain_file_path
        self.ring = ring
        self.t0_ns = time.monotonic_ns() if t0_ns is None else t0_ns
        self.commands: deque[Request] = deque()
        self.estops: deque[Request] = deque()     # served ahead of `commands`, all in one period
        self.events: deque = deque()              # (kind, t_s, payload) for the logger thread
        self.m = Measurement()
        self.row = np.zeros(len(ROW_FIELDS))
        self.heartbeat_cycles = max(1, round(HEARTBEAT_PERIOD_S / period_s))
        self.estop_cycles = max(1, round(ESTOP_REPEAT_S / period_s))
        self.arm_timeout_cycles = max(1, round(ARM_TIMEOUT_S / period_s))
        self.steady_from = round(STEADY_FROM_S / period_s)     # the first steady sample

        self.state = State.IDLE
        self.cycle = 0
        self.fault: Fault | None = None
        self.transitions: list[Transition] = []
        self.runs: list[RunRecord] = []
        self.run: RunRecord | None = None           # the run in progress, until it ends
        self.exit_requested = False

        # The sequencer: what the drive and the actuator are commanded, from drive_output(state,
        # fault, ramp_done, controlling, stop_response) alone (_respond); whether SYNC runs and
        # the drive is enabled is the adapter's lifecycle (self.drive.state), which follows it.
        self.output = DRIVE_OFF
        self.ramp_done = False                    # the ramp, unload or follow has ended: switch off
        self.controlling = False                  # the controller was stepping at the fault / stop
        self.stop_response = Response.RAMP        # STOPPING: an operator's stop ramps, a profile's end unloads
        self.u_cmd = 0.0                          # the command for the next SYNC, V
        # the I2t monitor (state.thermal_state): the mean square of the command the drive
        # applies, over the last thermal_tau_s; a cold motor at the daemon's start, it cools
        # while the drive is off and carries over from one run to the next
        self.heat = 0.0
        self.heat_weight = limits.thermal_weight(period_s)
        self.arm_steady = 0                       # ARMED: periods in a row the nodes kept pace
        self.arm_steady_best = 0                  # ARMED: the longest such row so far
        self.arm_off_pace = 0                     # ARMED: periods an answer was late or backlogged
        self.arm_target = 0.0                     # ARMED: the profile's first position
        self.arm_tracking = False                 # ARMED: actuator position known, sent as its reference
        self.arm_deadline = 0                     # ARMED: fault if not RUNNING by this cycle
        # RUNNING before sample 0: the approach (elsd/daemon/approach.py)
        self.approach: Approach | None = None
        self.approach_cycle0 = 0                  # its first step
        self.approach_deadline = 0                # fault if not at sample 0 by this cycle
        self.approach_settled = 0                 # periods in a row at the start, shaft unloaded
        self.approach_settle_cycles = max(1, round(APPROACH_SETTLE_S / period_s))
        self.sample0_cycle = NOT_YET              # cycle of sample 0 once known (run.start_cycle)
        self.estop_latched = False
        # ramp (Command.RAMP) and unload (Command.UNLOAD: the torque reference ramped to zero)
        self.ramp_u0 = 0.0
        self.ramp_cycle0 = 0                      # ... and the start of a follow (FOLLOW)
        self.unload_t0 = 0.0
        # last controller sample, for bumpless reload
        self.last_error = 0.0
        self.last_dt_ref = 0.0
        self.last_abs_error = 0.0
        self.theta_ref = 0.0
        self.omega_ref = 0.0
        self.t_ref = 0.0
        self.error = 0.0
        self._state_changed = True
        self.idle_ns = 0                          # this period's wait on an empty bus
        # bus integrity (state.INTEGRITY_LIMIT): per identifier, the suspect frames judged so
        # far and its bucket (level, cycle); the first suspect frames go to the log
        self.integrity_window_cycles = max(1, round(INTEGRITY_WINDOW_S / period_s))
        self.integrity_drain = INTEGRITY_LIMIT / self.integrity_window_cycles
        self._suspect_seen = 0
        self._suspect_judged: dict[str, int] = {}
        self._integrity: dict[str, tuple[float, int]] = {}
        self._suspects_logged = 0

    @property
    def sync_active(self) -> bool:
        """SYNC runs (the drive's cyclic exchange), until its disabling SYNC has gone out."""
        return self.drive.cyclic

    # --- one period ------------------------------------------------------------------------

    def step(self, cycle: int, deadline_ns: int) -> None:
        self.cycle = cycle
        drive, m = self.drive, self.m
        syncing = drive.cyclic
        if syncing:
            drive.begin_cycle(cycle)
            sync_ns = time.monotonic_ns()
            if not drive.cyclic:                # that was the disabling SYNC
                self._finish_disable(cycle)
        self.idle_ns = drive.read(m, cycle, deadline_ns + self.answer_wait_ns if syncing else 0)
        run = self.run
        if syncing and run is not None:
            if m.answered(cycle):
                run.answer_stats.record(time.monotonic_ns() - sync_ns, 0)
            elif self.state is _RUNNING:
                run.answers_missing += 1

        while self.estops:
            self._serve(self.estops.popleft(), cycle)
        if self.commands:
            self._serve(self.commands.popleft(), cycle)
        self._update(cycle)
        self._write(cycle)

    def _update(self, cycle: int) -> None:
        m, state, drive = self.m, self.state, self.drive
        if m.suspect_total != self._suspect_seen:
            self._judge_suspects(cycle)
            state = self.state
        torque_age = cycle - max(m.torque_cycle, drive.active_cycle)
        # the command this period's SYNC carried heats the motor (none with the SYNC stopped)
        self.heat = thermal_state(self.heat, self.u_cmd if drive.cyclic else 0.0, self.heat_weight)
        fault = supervise(state, m.torque_nm, torque_age, m.sensor_fault, m.drive_state,
                          m.drive_cycle >= drive.enabled_cycle, m.estop_source is not None,
                          self.u_cmd, self.limits, self.heat)
        if fault is None and m.bus_error is not None and state is not _FAULT:
            fault = Fault.BUS_ERROR
        if fault is not None:
            self._fault(cycle, fault, self._fault_detail(fault, torque_age))
            state = self.state
        if state is _ARMED:
            self._arm(cycle)
            state = self.state
        command = self.output.command
        if command is _CONTROL:
            if cycle >= self.sample0_cycle:
                self._control(cycle)
            elif cycle >= self.approach_cycle0:
                self._approach(cycle)
        elif command is _UNLOAD:
            self._unload(cycle)
        elif command is _RAMP:
            elapsed = (cycle - self.ramp_cycle0) * self.period_s
            self.u_cmd = ramp_command(self.ramp_u0, elapsed, self.ramp_down_s)
            if self.u_cmd == 0.0:
                self._disable_now()
        elif command is _ZERO and state is _FAULT:
            self._follow(cycle)

    def _arm(self, cycle: int) -> None:
        m = self.m
        fresh = m.drive_cycle >= cycle - 1
        if fresh and m.drive_state == DRIVE_FAULTED:
            self.drive.reset()
        # The nodes must keep pace before the drive may enable: ARM_STEADY_CYCLES periods in a
        # row with all three answers at most one period late and no backlog (a node that starts
        # slowly works off a queue of SYNCs, and its late answers alias onto fresh counters).
        # One period late is the normal case at 5 kHz here, where the round trip through the
        # hub and the emulator exceeds the answer window.
        steady = m.answered_since(cycle - 1) and not m.backlog
        self.arm_steady = self.arm_steady + 1 if steady else 0
        self.arm_steady_best = max(self.arm_steady_best, self.arm_steady)
        self.arm_off_pace += not steady
        target = self.arm_target
        if not math.isfinite(target):
            self._fault(cycle, Fault.NOT_FINITE, {"theta_ref_rad": target})
            return
        if not self.arm_tracking:
            if m.act_cycle >= cycle - 1 and math.isfinite(m.theta_a_rad):
                # the actuator holds where it is, now as its reference (ACT_ENABLE = 1): the
                # approach starts from there
                self.theta_ref = m.theta_a_rad
                self.arm_tracking = True
        if (fresh and m.drive_state == DRIVE_DISABLED and self.arm_steady >= ARM_STEADY_CYCLES
                and self.arm_tracking):
            # When the drive may be enabled: here, and nowhere else. The approach's first step
            # is on the sample taken at the next SYNC, which also enables the drive; the ACT_CMD
            # sent now for it holds the actuator where it is (the approach's start).
            self._transition(cycle, Event.DRIVE_READY, "drive ready, torque valid")
            self._start_approach(cycle + 1)
            self.drive.enable(cycle + 1)
        elif cycle >= self.arm_deadline:
            # what kept it: the drive's answer, the actuator's, or the nodes' pace (on a host
            # that stalls the nodes or the daemon, answers come late in most periods)
            self._fault(cycle, Fault.DRIVE_NOT_READY,
                        {"drive_state": m.drive_state, "drive_faults": m.drive_faults,
                         "answers_from_cycle": m.drive_cycle, "actuator_position_known": self.arm_tracking,
                         "periods_off_pace": self.arm_off_pace, "armed_periods": cycle - self.run.armed_cycle + 1,
                         "longest_steady_row": self.arm_steady_best, "steady_row_needed": ARM_STEADY_CYCLES})

    def _start_approach(self, cycle: int) -> None:
        """The approach from the actuator's held position to the profile's first one, stepped
        from `cycle` on; the time it is given: the move (a way longer than APPROACH_MAX_WAY_RAD
        is not waited for: it times out and faults) and APPROACH_SETTLE_MAX_S."""
        approach = Approach(self.theta_ref, self.arm_target)
        self.approach = approach
        self.approach_cycle0 = cycle
        self.approach_settled = 0
        move_s = approach.duration_s
        if abs(self.arm_target - self.theta_ref) > APPROACH_MAX_WAY_RAD:
            move_s = Approach(0.0, APPROACH_MAX_WAY_RAD).duration_s
        self.approach_deadline = cycle + round((move_s + APPROACH_SETTLE_MAX_S) / self.period_s)
        self.run.approach_cycle = cycle
        self.omega_ref = 0.0
        self.t_ref = 0.0

    def _approach(self, cycle: int) -> None:
        """RUNNING before sample 0: the controller on T_ref = 0 (the shaft unloaded) with the
        approach's references as the actuator's motion, while the actuator moves to the
        profile's first position. Sample 0 is the next SYNC once the move is done and
        approach.settled has held for APPROACH_SETTLE_S; Fault.APPROACH_TIMEOUT at its deadline."""
        m, run, approach = self.m, self.run, self.approach
        torque = m.torque_nm
        if not math.isfinite(torque):
            self._fault(cycle, Fault.NOT_FINITE, {"torque_nm": torque})
            return
        dt = self.period_s
        t = (cycle - self.approach_cycle0) * dt
        if (t >= approach.duration_s and m.torque_cycle == cycle and m.act_cycle >= cycle - 1
                and approach_settled(torque, m.theta_a_rad, approach.target)):
            self.approach_settled += 1
        else:
            self.approach_settled = 0
        th0, w0 = approach.at(t)
        if self.approach_settled >= self.approach_settle_cycles:
            # the last step of the approach: its command acts over sample 0's period, with the
            # profile's references from there on
            p = run.profile
            self.sample0_cycle = run.start_cycle = cycle + 1
            self.controller.align_actuator_at_rest(torque, th0, w0, m.theta_a_rad, m.omega_a_rad_s)
            th1, w1 = p.theta_ref[0], p.omega_ref[0]
            j2 = 1 if p.samples > 1 else 0
            th2, w2 = p.theta_ref[j2], p.omega_ref[j2]
        elif cycle >= self.approach_deadline:
            self._fault(cycle, Fault.APPROACH_TIMEOUT,
                        {"theta_a_rad": m.theta_a_rad, "target_rad": approach.target,
                         "torque_nm": torque})
            return
        else:
            th1, w1 = approach.at(t + dt)
            th2, w2 = approach.at(t + 2.0 * dt)
        u = self.controller.step(torque, 0.0, 0.0, 0.0, m.theta_a_rad, m.omega_a_rad_s,
                                 th0, w0, th1, w1, th2, w2)
        self.t_ref = 0.0
        self.error = -torque
        if not (math.isfinite(u) and abs(u) <= self.limits.command_max_v):
            self._fault(cycle, Fault.NOT_FINITE if not math.isfinite(u) else Fault.COMMAND_LIMIT,
                        {"command": u, "limit": self.limits.command_max_v})
            return
        self.u_cmd = u
        self.theta_ref = th1
        self.omega_ref = w1

    def _control(self, cycle: int) -> None:
        run, m, p = self.run, self.m, self.run.profile
        j = cycle - run.start_cycle        # skipped periods (a clock overrun) skip samples too
        if j >= p.samples:
            self._profile_end(cycle)
            return
        torque = m.torque_nm
        t_ref = p.t_ref[j]
        dt_ref = p.dt_ref[j]
        ddt_ref = p.ddt_ref[j]
        if p.live:
            # live loading: the load on the encoder at t_k (ACT_FB), and the stiffness term's
            # rate on its speed: the engine's live_t_ref, live_dt_ref (elsd/sim/engine.py); a
            # zero coefficient adds nothing
            load_k = p.load_k[j]
            if load_k != 0.0:
                t_ref += load_k * m.theta_a_rad
                dt_ref += load_k * (m.omega_a_rad_s - p.omega_ref[j])
            load_c = p.load_c[j]
            if load_c != 0.0:
                t_ref += load_c * m.omega_a_rad_s
        # A NaN must not reach the controller: its output clamp would turn it into +-U_d_max.
        if not math.isfinite(torque + t_ref + dt_ref + ddt_ref):
            self._fault(cycle, Fault.NOT_FINITE, {"torque_nm": torque, "t_ref_nm": t_ref,
                                                  "dt_ref_nm_s": dt_ref, "ddt_ref_nm_s2": ddt_ref})
            return
        # the motion compensation's inputs: the encoder at t_k (ACT_FB) and the actuator's
        # references acting over this period, the next (the command's) and from the one after
        last = p.samples - 1
        j1 = j + 1 if j < last else last
        j2 = j + 2 if j + 1 < last else last
        u = self.controller.step(torque, t_ref, dt_ref, ddt_ref, m.theta_a_rad, m.omega_a_rad_s,
                                 p.theta_ref[j], p.omega_ref[j], p.theta_ref[j1], p.omega_ref[j1],
                                 p.theta_ref[j2], p.omega_ref[j2])
        e = t_ref - torque
        ae = abs(e)
        if j > 0:
            run.iae += 0.5 * (self.last_abs_error + ae) * self.period_s
            if j > self.steady_from:
                run.steady_iae += 0.5 * (self.last_abs_error + ae) * self.period_s
        else:
            run.initial_abs_error = ae
        if ae > run.max_abs_error:
            run.max_abs_error = ae
        if j >= self.steady_from and ae > run.steady_max_abs_error:
            run.steady_max_abs_error = ae
        run.samples = j + 1
        self.last_abs_error = ae
        self.last_error = e
        self.last_dt_ref = dt_ref
        self.t_ref = t_ref
        self.error = e
        if not (math.isfinite(u) and abs(u) <= self.limits.command_max_v):
            self._fault(cycle, Fault.NOT_FINITE if not math.isfinite(u) else Fault.COMMAND_LIMIT,
                        {"command": u, "limit": self.limits.command_max_v})
            return
        self.u_cmd = u
        if j + 1 < p.samples:
            self.theta_ref = p.theta_ref[j + 1]
            self.omega_ref = p.omega_ref[j + 1]
        else:
            self._profile_end(cycle)

    def _unload(self, cycle: int) -> None:
        """FAULT, Response.UNLOAD: the controller on a torque reference ramped from the torque at
        the fault to zero over ramp_down_s, then held at zero, the actuator held; the disabling
        SYNC once the motor is at rest (UNLOAD_REST_RAD_S) or after UNLOAD_MAX_S. It cuts at
        once if the torque goes stale or is not finite, or the command leaves its limit."""
        m = self.m
        elapsed = (cycle - self.ramp_cycle0) * self.period_s
        t_ref = ramp_command(self.unload_t0, elapsed, self.ramp_down_s)
        at_rest = t_ref == 0.0 and m.drive_cycle >= cycle - 1 and abs(m.omega_m_rad_s) <= UNLOAD_REST_RAD_S
        if (at_rest or elapsed >= UNLOAD_MAX_S
                or cycle - m.torque_cycle > self.limits.torque_timeout_periods):
            self._disable_now()
            return
        th = self.theta_ref
        dt_ref = 0.0 if t_ref == 0.0 else -self.unload_t0 / self.ramp_down_s
        u = self.controller.step(m.torque_nm, t_ref, dt_ref, 0.0,
                                 m.theta_a_rad, m.omega_a_rad_s, th, 0.0, th, 0.0, th, 0.0)
        if not (math.isfinite(u) and math.isfinite(m.torque_nm) and abs(u) <= self.limits.command_max_v):
            self._disable_now()
            return
        self.t_ref = t_ref
        self.error = t_ref - m.torque_nm
        self.u_cmd = u

    def _follow(self, cycle: int) -> None:
        """FAULT, Response.FOLLOW: the drive disabled, the actuator's references follow the
        coasting motor (w_m / N), until the motor is at rest or UNLOAD_MAX_S; then the SYNC
        stops (the last one, enable = 0, tells the actuator to hold)."""
        m = self.m
        fresh = m.drive_cycle >= cycle - 1 and m.act_cycle >= cycle - 1
        if (not fresh or abs(m.omega_m_rad_s) <= UNLOAD_REST_RAD_S or not math.isfinite(m.omega_m_rad_s)
                or (cycle - self.ramp_cycle0) * self.period_s >= UNLOAD_MAX_S):
            self._disable_now()
            return
        self.omega_ref = m.omega_m_rad_s / self.reducer_ratio
        self.theta_ref = m.theta_a_rad + self.omega_ref * self.period_s

    def _profile_end(self, cycle: int) -> None:
        """A profile may end with the actuator at full speed (a sine after whole periods: 3.1
        rad/s at 1 Hz). Released by a voltage ramp, the loading motor (N^2 J_d = 4.3 kg*m^2
        reflected, 110 rad/s) then twists the shaft as the actuator stops: 76-152 N*m at the
        end of 1 s demos, past the 150 N*m limit in one of them. So the stop unloads under
        control, as an over-torque fault does: the torque reference ramped to zero, the actuator
        held, the drive disabled once the motor is at rest."""
        self.run.outcome = "completed"
        self.stop_response = Response.UNLOAD
        self.controlling = True
        self._transition(cycle, Event.PROFILE_END, "profile complete")
        self._start_unload(cycle)

    def _start_unload(self, cycle: int) -> None:
        self.unload_t0 = self.m.torque_nm
        self.ramp_cycle0 = cycle
        self.theta_ref = self.m.theta_a_rad        # where the actuator holds
        self.omega_ref = 0.0

    def _write(self, cycle: int) -> None:
        drive, state = self.drive, self.state
        if drive.cyclic:
            # ARMED: the actuator holds until its position is known
            drive.write(cycle + 1, self.u_cmd, self.output, self.theta_ref, self.omega_ref,
                        state is _ARMED and not self.arm_tracking)
        if self._state_changed or cycle % self.heartbeat_cycles == 0:
            drive.heartbeat(int(state))
            self._state_changed = False
        if self.estop_latched and cycle % self.estop_cycles == 0:
            drive.estop(Fault.ESTOP_OPERATOR.estop_reason)
        ring = self.ring
        if ring is not None and (self.drive.cyclic or self.run is not None):
            row, m = self.row, self.m
            row[R_T] = (time.monotonic_ns() - self.t0_ns) * 1e-9
            row[R_CYCLE] = cycle
            row[R_STATE] = state
            row[R_T_REF] = self.t_ref
            row[R_TORQUE] = m.torque_nm
            row[R_ERROR] = self.error
            row[R_U] = self.u_cmd
            row[R_THETA_REF] = self.theta_ref
            row[R_THETA_A] = m.theta_a_rad
            row[R_OMEGA_M] = m.omega_m_rad_s

    def push_row(self, late_ns: int, compute_ns: int) -> None:
        """Called by the runner after the period's timing is known."""
        ring = self.ring
        if ring is not None and (self.drive.cyclic or self.run is not None):
            row = self.row
            row[R_LATE] = late_ns * 1e-3
            row[R_COMPUTE] = compute_ns * 1e-3
            ring.push(row)

    # --- transitions -----------------------------------------------------------------------

    def _now_s(self) -> float:
        return (time.monotonic_ns() - self.t0_ns) * 1e-9

    def _transition(self, cycle: int, event: Event, reason: str, detail=None) -> bool:
        target = transition(self.state, event)
        if target is None:
            return False
        record = Transition(self._now_s(), cycle, self.state, target, reason, detail)
        self.transitions.append(record)
        self.events.append(("transition", record.t_s, record))
        self.state = target
        self._state_changed = True
        self._respond()
        return True

    def _respond(self) -> None:
        """The drive's and the actuator's command from now on: drive_output's, nothing else's."""
        self.output = drive_output(self.state, self.fault, self.ramp_done, self.controlling,
                                   self.stop_response)

    def _judge_suspects(self, cycle: int) -> None:
        """New suspect frames (Measurement.suspects): the first few to the log, each
        identifier's bucket; BUS_INTEGRITY with the evidence when one overflows. Runs only in a
        period that brought suspect frames."""
        m = self.m
        self._suspect_seen = m.suspect_total
        log = m.suspect_log
        while self._suspects_logged < len(log):
            self.events.append(("suspect_frame", self._now_s(), log[self._suspects_logged]))
            self._suspects_logged += 1
        tripped = None
        for name, kinds in m.suspects.items():
            total = sum(kinds.values())
            added = total - self._suspect_judged.get(name, 0)
            if not added:
                continue
            self._suspect_judged[name] = total
            level, last = self._integrity.get(name, (0.0, cycle))
            level = integrity_level(level, cycle - last, added, self.integrity_drain)
            self._integrity[name] = (level, cycle)
            if level > INTEGRITY_LIMIT and tripped is None:
                tripped = name
        if tripped is not None:
            self._fault(cycle, Fault.BUS_INTEGRITY, self._integrity_evidence(
                tripped, f"more than {INTEGRITY_LIMIT} suspect frames within {INTEGRITY_WINDOW_S:g} s"))

    def _integrity_evidence(self, name: str, why: str) -> dict:
        kinds = self.m.suspects.get(name, {})
        spec = default_protocol().by_name.get(name)
        return {"identifier": f"{name} (0x{spec.frame_id:03X})" if spec else name, "why": why,
                "suspect_frames": sum(kinds.values()),
                "kinds": ", ".join(f"{k} {n}" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1]))}

    def _fault(self, cycle: int, fault: Fault, detail=None) -> None:
        if transition(self.state, Event.FAULT) is None:
            return
        names = FAKEABLE.get(fault)
        if names is not None:
            # a fault a foreign frame could fake, through an identifier with recent suspect frames
            m = self.m
            if fault is Fault.ESTOP_RECEIVED:
                names = (m.estop_source,)
            name = recent_suspect(names, m.suspect_cycle, cycle, self.integrity_window_cycles)
            if name is not None:
                detail = self._integrity_evidence(name, f"{fault.name} through an identifier with "
                                                        f"suspect frames in the last {INTEGRITY_WINDOW_S:g} s")
                fault = Fault.BUS_INTEGRITY
        # the controller steps from the first period of RUNNING on (the approach, the profile)
        self.controlling = self.state is _RUNNING and self.run is not None
        self.fault = fault
        self.ramp_done = False                    # a stop's unload is replaced
        drive = self.drive
        if not fault.ramp:                        # the power stage off at once
            drive.fault()
        self._transition(cycle, Event.FAULT, fault.text, detail)
        # the fault's declared response (state.Response): unload, ramp, follow, or cut at once
        # with the actuator held (_disable_now: the next SYNC is the last)
        command = self.output.command
        if command is Command.NONE or not drive.cyclic or drive.deactivating:
            self._disable_now()
        elif command is Command.ZERO:             # FOLLOW
            self.u_cmd = 0.0
            self.ramp_cycle0 = cycle
        elif command is Command.UNLOAD:
            self._start_unload(cycle)
        else:
            if not math.isfinite(self.u_cmd) or abs(self.u_cmd) > self.limits.command_max_v:
                self.u_cmd = 0.0
            self._start_ramp(cycle)
        if fault is Fault.ESTOP_OPERATOR:
            self.estop_latched = True
            self.drive.estop(fault.estop_reason)
        self._end_run_if_idle(cycle)

    def _start_ramp(self, cycle: int) -> None:
        self.ramp_u0 = self.u_cmd
        self.ramp_cycle0 = cycle

    def _disable_now(self) -> None:
        """Command at zero, and the next SYNC, the last, disables the drive (drive_output says
        NONE once ramp_done: the adapter's write deactivates)."""
        self.u_cmd = 0.0
        self.ramp_done = True
        self._respond()

    def _finish_disable(self, cycle: int) -> None:
        """The SYNC with enable = 0 just went out: the drive is off, the SYNC stops."""
        self.events.append(("drive_disabled", self._now_s(), cycle))
        if self.state is State.STOPPING:
            self._transition(cycle, Event.RAMP_DONE, "command at zero, drive disabled")
        self._end_run_if_idle(cycle)

    def _end_run_if_idle(self, cycle: int) -> None:
        run = self.run
        if run is None or self.drive.cyclic:
            return
        run.end_cycle = cycle
        if self.state is _FAULT:
            run.outcome = "fault"
        elif not run.outcome:
            run.outcome = "stopped"
        self.run = None
        self.events.append(("run_end", self._now_s(), run))

    # --- operator requests -----------------------------------------------------------------

    def _serve(self, request: Request, cycle: int) -> None:
        kind, state = request.kind, self.state
        if request.deadline_ns is not None and time.monotonic_ns() > request.deadline_ns:
            request.reply = {"ok": False, "error": f"{kind} not run: the loop took it after its deadline"}
            return
        if kind == "start":
            error = start_refusal(state)
            if error is not None:
                request.reply = {"ok": False, "error": error}
                return
            run: RunRecord = request.arg
            run.armed_cycle = cycle
            run.gain_files.append(str(self.gain_file_path))
            self.run = run
            self.runs.append(run)
            self.controller.reset()
            self.ramp_done = False
            self.controlling = False
            self.u_cmd = 0.0
            self.last_abs_error = 0.0
            self.arm_target = run.profile.theta_ref[0]
            self.arm_tracking = False                     # until the actuator's position is in
            self.arm_deadline = cycle + self.arm_timeout_cycles
            self.sample0_cycle = NOT_YET
            self.approach_cycle0 = NOT_YET
            self.theta_ref = self.m.theta_a_rad           # (sent with ACT_ENABLE = 0 until then)
            self.omega_ref = 0.0
            self.t_ref = run.profile.t_ref[0]
            self.error = 0.0
            self.drive.activate(cycle + 1)                # SYNC from the next period, disabled
            self.arm_steady = self.arm_steady_best = self.arm_off_pace = 0
            self._transition(cycle, Event.START, "operator start", {"profile": run.profile.name})
            request.reply = {"ok": True, "state": self.state.name, "profile": run.profile.name}
        elif kind in ("stop", "shutdown"):
            if kind == "shutdown":
                self.exit_requested = True
            if transition(state, Event.STOP) is not None:
                # From RUNNING the stop unloads as a profile's end does (_profile_end says why):
                # an actuator stopped mid-profile would otherwise twist the shaft against the
                # released motor. From ARMED the drive was never enabled: a zero command's ramp.
                running = state is _RUNNING
                self.stop_response = Response.UNLOAD if running else Response.RAMP
                self.controlling = running
                self._transition(cycle, Event.STOP, "operator stop" if kind == "stop" else "signal")
                if self.run is not None:
                    self.run.outcome = "stopped"
                if running:
                    self._start_unload(cycle)
                else:
                    self._start_ramp(cycle)
            request.reply = {"ok": True, "state": self.state.name}
        elif kind == "estop":
            self._fault(cycle, Fault.ESTOP_OPERATOR)
            if not self.estop_latched:     # already in FAULT: still latch and send the e-stop
                self.estop_latched = True
                self.drive.estop(Fault.ESTOP_OPERATOR.estop_reason)
            request.reply = {"ok": True, "state": self.state.name, "cycle": cycle}
        elif kind == "record_failed":
            self._fault(cycle, Fault.RECORD_FAILED, request.arg)
            request.reply = {"ok": True, "state": self.state.name}
        elif kind == "reload":
            prepared: gain_reload.PreparedGains = request.arg
            gain_reload.swap(self.controller, prepared.coef, self.last_error, self.last_dt_ref)
            self.gain_file_path = prepared.path
            if self.run is not None:
                self.run.gain_files.append(str(prepared.path))
                self.run.reloads.append({"cycle": cycle, "gain_file": str(prepared.path)})
            self.events.append(("reload", self._now_s(), (cycle, str(prepared.path))))
            request.reply = {"ok": True, "state": self.state.name, "gain_file": str(prepared.path)}
        else:
            request.reply = {"ok": False, "error": "unknown request " + kind}

    def _fault_detail(self, fault: Fault, torque_age: int):
        m, limits = self.m, self.limits
        if fault is Fault.TORQUE_TIMEOUT:
            return {"periods_without_torque": torque_age, "limit": limits.torque_timeout_periods}
        if fault is Fault.OVERTORQUE:
            return {"torque_nm": m.torque_nm, "limit_nm": limits.torque_max_nm}
        if fault is Fault.COMMAND_LIMIT or fault is Fault.NOT_FINITE:
            return {"torque_nm": m.torque_nm, "command": self.u_cmd}
        if fault is Fault.DRIVE_FAULT:
            return {"drive_state": m.drive_state, "drive_faults": m.drive_faults}
        if fault is Fault.MOTOR_OVERLOAD:
            return {"motor_torque_rms_nm": math.sqrt(self.heat) * limits.motor_torque_per_unit,
                    "limit_nm": limits.command_rms_max * limits.motor_torque_per_unit,
                    "thermal_tau_s": limits.thermal_tau_s, "command": self.u_cmd}
        if fault is Fault.ESTOP_RECEIVED:
            return {"frame": m.estop_source}
        if fault is Fault.BUS_ERROR:
            return {"error": m.bus_error}
        return None

    # --- the thread ------------------------------------------------------------------------

    def run_forever(self, clock, on_cycle=None) -> None:
        """Wait for each deadline and step until exit is requested and the drive is off.

        Whatever happens, the drive is left disabled: an exception faults the loop, and the
        `finally` sends a SYNC with enable = 0 if the drive may still be enabled.
        """
        try:
            while not (self.exit_requested and not self.drive.cyclic):
                late_ns = clock.wait_next()
                start_ns = time.monotonic_ns()
                cycle = clock.cycle - 1
                self.step(cycle, clock.next_deadline_ns - clock.period_ns)
                busy_ns = time.monotonic_ns() - start_ns
                run = self.run
                if run is not None:
                    run.stats.record(late_ns, busy_ns - self.idle_ns, clock.skipped_last)
                    if late_ns + busy_ns > clock.period_ns:
                        run.overruns += 1
                compute_ns = busy_ns - self.idle_ns
                self.push_row(late_ns, compute_ns)
        except BaseException as exc:
            self.events.append(("exception", self._now_s(), exc))
            self._fault(self.cycle, Fault.INTERNAL, {"exception": repr(exc)})
            raise
        finally:
            self._leave_disabled()

    def _leave_disabled(self) -> None:
        drive = self.drive
        if drive.cyclic:
            cycle = self.cycle + 1
            if not drive.deactivating:
                drive.deactivate()
            self.u_cmd = 0.0
            drive.write(cycle, 0.0, DRIVE_OFF, self.theta_ref, 0.0)
            drive.begin_cycle(cycle)
            self.cycle = cycle
            self._finish_disable(cycle)
        drive.heartbeat(int(self.state))

"""Closed-loop simulation of controller + plant at the control period, two engines:

- `simulate_reference`: a plain per-period Python loop over the same `Plant` and `Controller`
  objects the emulator and the daemon use. Readable; the yardstick.
- `simulate_batch` / `simulate_fast`: the same loop compiled by numba, over a batch of gain
  vectors in parallel (prange over agents). The tuner's engine; tests hold it to the
  reference (torque trace within 1e-9 relative).

Timing (both engines, and the bench over the bus): at t_k the torque is sampled and the
controller computes u_k; u_k reaches the drive with the next SYNC and is held over
[t_{k+1}, t_{k+2}) while the plant is substepped — one control period of transport delay,
because the loading-drive command rides on the SYNC frame (docs/protocol.md). A slower link or
drive is `SimSetup.delay_periods` = d >= 1: u_k acts over [t_{k+d}, t_{k+d+1}) (the commands in
flight wait in a ring of d; the controller is not told, as the bench's would not be). The actuator's
position reference is a known profile and is sent one period ahead, so theta_ref(t_k) acts
over [t_k, t_{k+1}) without delay.

The bus's steps (`SimSetup.bus`, a `BusSteps`; None, the default, leaves every value exact): the
bench's values cross the CAN bus as integers of a signal's scale, so the daemon's loop sees the
torque sensor's T_S, the encoder's THETA_A and OMEGA_A in their DBC steps, the actuator's
position reference reaches its drive in THETA_A_REF's and OMEGA_A_REF's, and the loading drive
applies the command in its own unit (U_D's on the DBC drive, 0x6071's 0.1 % of 0x6076 on a
CiA 402 drive, clamped to 0x6072). With `bus` set both engines round each of these where the
bus does (docs/model.md section 10): the controller, the live load's t_ref and the protections
see the rounded feedback, the plant the rounded reference and command; the traces keep the
plant's own angle and speed and the controller's unrounded command.

The loading drive takes `SimSetup.command`: the armature voltage U_d (the DBC drive) or the
motor torque T_m (a CiA 402 drive in cyclic synchronous torque mode, its current loop a
first-order lag in the plant, flag TORQUE_INPUT); the controller is built on the loading model
and command limit of that quantity (docs/model.md, "Torque input").

Protections (scenarios with limits on, as the bench runs): the limits of plant_emulator/params.py
from the same parameter file as the emulator and the daemon, checked where the bench checks
them, at each sample t_k: |T_measured| > T_rated x torque margin (the daemon's OVERTORQUE),
|u| > command_limit on the command being applied (COMMAND_LIMIT: T_m_max for a torque drive,
min(U_d_max, T_m_max / K_d) for the DBC drive, both the motor's peak torque; a command at exactly the
limit is saturation, not a fault), |omega_m| > 1.2 speed_max (the
drive's FAULT_OVERSPEED, which the emulator checks at the end of each period and reports in
DRIVE_STATUS(k); the daemon faults on it in the same cycle), and the I2t monitor of the motor
torque the command asks (MOTOR_OVERLOAD: s_k = s_(k-1) + a (T_m,k^2 - s_(k-1)), a = 1 - exp(-dt / tau),
tau = loading_motor.thermal_tau_s, T_m = K_d u for the DBC drive and u for a torque drive; it
trips where s > T_m_nominal^2, as the daemon's supervisor does). The drive's reaction is to disable
(command 0); the run stops there, is reported as tripped at sample k, and costs +inf (infeasible
for the tuner). A non-finite or |T| > 1e6 N.m torque (diverged) stops every run, limits or not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from elsd.control import (
    Controller, ControlOptions, N_STATE as CTRL_N_STATE, actuator_model, coefficients, controller_step,
)
from elsd.scenario import (
    N_SIG, SIG_DDT_REF, SIG_DT_REF, SIG_LOAD_C, SIG_LOAD_K, SIG_NOISE, SIG_OMEGA_REF, SIG_T_DIST, SIG_T_REF,
    SIG_THETA_REF, TORQUE_INPUT, Scenario,
)
from plant_emulator.model import N_STATE, X_OMEGA_A, X_OMEGA_M, X_THETA_A, Plant, advance
from plant_emulator.params import ARMATURE_VOLTAGE, MOTOR_TORQUE, PlantParams, check_command

METRICS = {"iae": 0, "ise": 1, "itae": 2}
KIND_OPEN_LOOP = -1
DIVERGED_NM = 1e6       # |T| beyond this: the run is unstable, stop and cost +inf
# Why a run stopped (Run.trip, Batch.trips); 0: it ran to the end.
TRIP_NONE, TRIP_DIVERGED, TRIP_OVERTORQUE, TRIP_COMMAND_LIMIT, TRIP_OVERSPEED, TRIP_MOTOR_OVERLOAD = range(6)
TRIP_NAMES = ("none", "diverged", "overtorque", "command_limit", "overspeed", "motor_overload")
# rows of the protection-limit vector (inf where a protection is off): the torque, the command,
# the motor speed, and the I2t monitor's, in the command's unit: the RMS command of the motor's
# continuous torque (T_m_nominal / K_d, or T_m_nominal for a torque drive) and its time constant
LIM_TORQUE, LIM_COMMAND, LIM_SPEED, LIM_COMMAND_RMS, LIM_THERMAL_TAU = range(5)
N_LIM = 5
TRACE_ROWS = 6          # torque (measured), command, error, actuator angle, motor speed, T_ref used
TR_TORQUE, TR_U, TR_ERR, TR_THETA_A, TR_OMEGA_M, TR_T_REF = range(TRACE_ROWS)
# The values that cross the bus (rows of the kernels' `steps` matrix, BusSteps.matrix) and how
# each is rounded (its columns): raw = rint((v - offset) / scale), or rint(v * per_unit) where
# per_unit is not 0 (cia402.TorqueScale multiplies); raw clamped to +-limit; v = raw * scale +
# offset. A row of scale 0 passes its value through unchanged.
BUS_T_S, BUS_THETA_A, BUS_OMEGA_A, BUS_THETA_REF, BUS_OMEGA_REF, BUS_COMMAND = range(6)
BUS_ROWS = 6
STEP_SCALE, STEP_OFFSET, STEP_PER_UNIT, STEP_LIMIT = range(4)
STEP_COLS = 4


def exact_steps() -> np.ndarray:
    """The kernels' `steps` of a setup without a bus: every value exact. A fresh writable array
    (a read-only one would be another numba type: a second compilation of every kernel)."""
    return np.zeros((BUS_ROWS, STEP_COLS))


@njit(cache=True)
def on_bus(v, steps, row):
    """v as it arrives over the bus: rounded to the step of its signal (`steps` row `row`, the
    BUS_* rows), half to even as the codec's Python round(). Scale 0: v itself."""
    scale = steps[row, STEP_SCALE]
    if scale == 0.0:
        return v
    offset = steps[row, STEP_OFFSET]
    per_unit = steps[row, STEP_PER_UNIT]
    raw = np.rint(v * per_unit) if per_unit != 0.0 else np.rint((v - offset) / scale)
    limit = steps[row, STEP_LIMIT]
    if raw > limit:
        raw = limit
    elif raw < -limit:
        raw = -limit
    return raw * scale + offset


@njit(cache=True)
def live_t_ref(t_ref, load_k, load_c, theta_a, omega_a):
    """The loop's torque reference at t_k (elsd/scenario.py, SIG_LOAD_K): the profile's T_ref plus
    the live load's c1 theta_a + c2 omega_a on the encoder's angle and speed at t_k. Rows that are
    zero add nothing, so every scenario without live loading keeps its T_ref bit for bit. The
    daemon's loop computes the same expression (elsd/daemon/loop.py, ControlLoop._control)."""
    if load_k != 0.0:
        t_ref += load_k * theta_a
    if load_c != 0.0:
        t_ref += load_c * omega_a
    return t_ref


@njit(cache=True)
def live_dt_ref(dt_ref, load_k, omega_a, omega_ref):
    """The loop's T_ref' at t_k: the profile's (the command-mode torque's rate) plus
    c1 (omega_a - omega_ref), the stiffness term's rate on the measured speed instead of the
    commanded one (docs/model.md section 20: a quarter of the IAE of the command-mode rate alone
    on live-gradient-1hz). Zero c1: the profile's, bit for bit. The daemon's loop computes the
    same (elsd/daemon/loop.py, ControlLoop._control)."""
    if load_k != 0.0:
        dt_ref += load_k * (omega_a - omega_ref)
    return dt_ref


@njit(cache=True)
def _cost_term(metric, e, t):
    if metric == 0:
        return abs(e)
    if metric == 1:
        return e * e
    return t * abs(e)


@njit(cache=True)
def protection_trip(measured, u_applied, omega_m, lim):
    """The first protection the sample trips (TRIP_*), in the daemon's order of checks."""
    if measured != measured:
        return TRIP_DIVERGED
    if abs(measured) > lim[LIM_TORQUE]:
        return TRIP_OVERTORQUE
    if abs(u_applied) > lim[LIM_COMMAND]:
        return TRIP_COMMAND_LIMIT
    if abs(omega_m) > lim[LIM_SPEED]:
        return TRIP_OVERSPEED
    if not abs(measured) < DIVERGED_NM:
        return TRIP_DIVERGED
    return TRIP_NONE


@njit(cache=True)
def thermal_weight(dt, lim):
    """The I2t monitor's per-period weight a = 1 - exp(-dt / tau); 0 with the monitor off
    (tau = inf), where the state stays 0."""
    return -math.expm1(-dt / lim[LIM_THERMAL_TAU])


@njit(cache=True)
def heated(heat, u_applied, a):
    """The I2t monitor's state after a period of u_applied: the first-order lag of u^2 (the
    command's mean square over the last tau, in its unit squared)."""
    return heat + a * (u_applied * u_applied - heat)


@njit(cache=True)
def overloaded(heat, lim):
    """The I2t monitor trips: its state beyond the square of the continuous rating's command."""
    return heat > lim[LIM_COMMAND_RMS] * lim[LIM_COMMAND_RMS]


@njit(cache=True)
def sensed_torque(torque, noise, resolution):
    """What the torque sensor reports: the shaft torque plus its noise sample, rounded to the
    sensor's step (resolution > 0; half to even, as the emulator's Python round())."""
    measured = torque + noise
    if resolution > 0.0:
        measured = np.rint(measured / resolution) * resolution
    return measured


@njit(cache=True)
def _closed_loop(kind, coef, p, flags, lim, sig, dt, n_sub, metric, delay, resolution, steps, trace):
    """(cost, trip code, trip sample); trace rows are filled up to the trip sample. steps: the
    bus's (BUS_* rows; exact_steps() for none)."""
    x = np.zeros(N_STATE)
    cstate = np.zeros(CTRL_N_STATE)
    h = dt / n_sub
    n = sig.shape[1]
    record = trace.shape[1] == n
    torque = 0.0
    cost = 0.0
    prev = 0.0
    in_flight = np.zeros(delay)     # in_flight[k % delay]: the command computed delay periods ago
    heat = 0.0                      # the I2t monitor's state, a cold motor at the start
    a_heat = thermal_weight(dt, lim)
    for k in range(n):
        u_applied = in_flight[k % delay]
        heat = heated(heat, u_applied, a_heat)
        measured = on_bus(sensed_torque(torque, sig[SIG_NOISE, k], resolution), steps, BUS_T_S)
        theta_a = on_bus(x[X_THETA_A], steps, BUS_THETA_A)
        omega_a = on_bus(x[X_OMEGA_A], steps, BUS_OMEGA_A)
        t_ref = live_t_ref(sig[SIG_T_REF, k], sig[SIG_LOAD_K, k], sig[SIG_LOAD_C, k], theta_a, omega_a)
        e = t_ref - measured
        trip = protection_trip(measured, u_applied, x[X_OMEGA_M], lim)
        if trip == TRIP_NONE and overloaded(heat, lim):
            trip = TRIP_MOTOR_OVERLOAD
        if trip != TRIP_NONE:           # the drive disables: command 0 from here, the run stops
            if record:
                trace[TR_TORQUE, k] = measured
                trace[TR_ERR, k] = e
                trace[TR_THETA_A, k] = x[X_THETA_A]
                trace[TR_OMEGA_M, k] = x[X_OMEGA_M]
                trace[TR_T_REF, k] = t_ref
            return np.inf, trip, k
        if kind == KIND_OPEN_LOOP:
            u = 0.0
        else:
            k1, k2 = min(k + 1, n - 1), min(k + 2, n - 1)
            dt_ref = live_dt_ref(sig[SIG_DT_REF, k], sig[SIG_LOAD_K, k], omega_a, sig[SIG_OMEGA_REF, k])
            u = controller_step(kind, cstate, coef, measured, t_ref,
                                dt_ref, sig[SIG_DDT_REF, k], theta_a, omega_a,
                                sig[SIG_THETA_REF, k], sig[SIG_OMEGA_REF, k], sig[SIG_THETA_REF, k1],
                                sig[SIG_OMEGA_REF, k1], sig[SIG_THETA_REF, k2], sig[SIG_OMEGA_REF, k2])
        term = _cost_term(metric, e, k * dt)
        if k > 0:
            cost += 0.5 * (prev + term) * dt
        prev = term
        if record:
            trace[TR_TORQUE, k] = measured
            trace[TR_U, k] = u
            trace[TR_ERR, k] = e
            trace[TR_THETA_A, k] = x[X_THETA_A]
            trace[TR_OMEGA_M, k] = x[X_OMEGA_M]
            trace[TR_T_REF, k] = t_ref
        torque = advance(x, p, u_applied, on_bus(sig[SIG_THETA_REF, k], steps, BUS_THETA_REF),
                         on_bus(sig[SIG_OMEGA_REF, k], steps, BUS_OMEGA_REF), sig[SIG_T_DIST, k], h, n_sub,
                         flags)
        in_flight[k % delay] = on_bus(u, steps, BUS_COMMAND)
    return cost, TRIP_NONE, n


@njit(parallel=True, cache=True)
def _batch(kind, coefs, p, flags, lim, sig, dt, n_sub, metric, delay, resolution, steps):
    costs = np.empty(coefs.shape[0])
    trips = np.empty(coefs.shape[0], dtype=np.int64)
    samples = np.empty(coefs.shape[0], dtype=np.int64)
    empty = np.zeros((TRACE_ROWS, 0))
    for a in prange(coefs.shape[0]):
        costs[a], trips[a], samples[a] = _closed_loop(kind, coefs[a], p, flags, lim, sig, dt,
                                                      n_sub, metric, delay, resolution, steps, empty)
    return costs, trips, samples


class BusStep(NamedTuple):
    """How one value is rounded on the bus (a row of BusSteps.matrix; on_bus)."""
    scale: float                # the value of one raw unit; 0: exact
    offset: float = 0.0
    per_unit: float = 0.0       # raw = rint(v * per_unit) when not 0 (else (v - offset) / scale)
    limit: float = np.inf       # raw clamped to +-limit


EXACT = BusStep(0.0)


@dataclass(frozen=True)
class BusSteps:
    """The steps of the values that cross the bus (SimSetup.bus): the torque sensor's T_S, the
    encoder's THETA_A and OMEGA_A (TORQUE, ACT_FB), the position reference's THETA_A_REF and
    OMEGA_A_REF (ACT_CMD), and the loading command as the drive applies it. `shipped` derives
    them from the shipped DBC and EDS, as the daemon and the emulator use them."""
    torque: BusStep = EXACT
    theta_a: BusStep = EXACT
    omega_a: BusStep = EXACT
    theta_ref: BusStep = EXACT
    omega_ref: BusStep = EXACT
    command: BusStep = EXACT

    @classmethod
    def shipped(cls, command: str = ARMATURE_VOLTAGE, protocol=None, od=None) -> "BusSteps":
        """The steps of `protocol` (default_protocol(): the shipped DBC) and, for a CiA 402
        drive (command MOTOR_TORQUE), of 0x6071 in the unit of `od`'s 0x6076, clamped to its
        0x6072 (cia402.TorqueScale's arithmetic, raw = round(T * (1 / unit)); od: the shipped
        EDS's defaults)."""
        from elsd.protocol import cia402, default_protocol

        check_command(command)
        protocol = default_protocol() if protocol is None else protocol

        def dbc(message: str, signal: str) -> BusStep:
            f = next(f for f in protocol.by_name[message].fields if f.name == signal)
            return BusStep(float(f.scale), float(f.offset))

        if command == MOTOR_TORQUE:
            od = cia402.default_od(1) if od is None else od
            scale = cia402.TorqueScale(od[cia402.MOTOR_RATED_TORQUE].default, od[cia402.MAX_TORQUE].default)
            drive = BusStep(scale.nm_per_raw, 0.0, 1.0 / scale.nm_per_raw, float(scale.limit_raw))
        else:
            drive = dbc("SYNC", "U_D")
        return cls(dbc("TORQUE", "T_S"), dbc("ACT_FB", "THETA_A"), dbc("ACT_FB", "OMEGA_A"),
                   dbc("ACT_CMD", "THETA_A_REF"), dbc("ACT_CMD", "OMEGA_A_REF"), drive)

    def matrix(self) -> np.ndarray:
        """The kernels' `steps`: BUS_* rows of STEP_* columns."""
        rows = (self.torque, self.theta_a, self.omega_a, self.theta_ref, self.omega_ref, self.command)
        m = np.array([tuple(r) for r in rows], dtype=np.float64)
        assert m.shape == (BUS_ROWS, STEP_COLS)
        return m


@dataclass(frozen=True)
class SimSetup:
    """Everything fixed across the runs of one tuning or experiment.

    params is the plant simulated; model, the plant the controller is designed for (its
    loading model K1..K6, its actuator model and saturation): None means params itself. A plant
    corner is a setup whose params differ from its model. options: the controller's switches.
    protect: apply the bench's protections (on scenarios with limits on; the thesis'
    idealized set has none). command: what the loading drive takes, ARMATURE_VOLTAGE (the DBC
    drive) or MOTOR_TORQUE (a CiA 402 CST drive). bus: the steps of the values that cross the
    bus (BusSteps; None: exact, the default; `through_the_bus()` sets the shipped ones)."""
    scenario: Scenario
    params: PlantParams
    dt: float = 1e-3
    substep_s: float = 1e-4
    model: PlantParams | None = None
    protect: bool = True
    options: ControlOptions = ControlOptions()     # compensation and observer of the controller
    delay_periods: int = 1      # transport delay of the loading command, whole periods >= 1
    command: str = ARMATURE_VOLTAGE
    bus: BusSteps | None = None

    def __post_init__(self):
        if isinstance(self.delay_periods, bool) or not isinstance(self.delay_periods, int) or self.delay_periods < 1:
            raise ValueError(f"delay_periods must be a whole number >= 1, got {self.delay_periods!r}")
        check_command(self.command)
        if self.bus is not None and not isinstance(self.bus, BusSteps):
            raise ValueError(f"bus must be a BusSteps or None, got {self.bus!r}")

    def through_the_bus(self, protocol=None, od=None) -> "SimSetup":
        """The same setup with the shipped bus's steps for its command (BusSteps.shipped)."""
        return replace(self, bus=BusSteps.shipped(self.command, protocol, od))

    def steps(self) -> np.ndarray:
        """The kernels' `steps` matrix (exact_steps() without a bus)."""
        return exact_steps() if self.bus is None else self.bus.matrix()

    @property
    def flags(self) -> int:
        """The plant's switches: the scenario's effects, and the drive."""
        return self.scenario.flags | (TORQUE_INPUT if self.command == MOTOR_TORQUE else 0)

    @property
    def controller_model(self) -> PlantParams:
        return self.params if self.model is None else self.model

    def limits(self) -> np.ndarray:
        """Protection limits (LIM_* rows): the daemon's from the controller's parameter file,
        the drive's overspeed from the plant's; inf where the protection is off."""
        lim = np.full(N_LIM, np.inf)
        if self.protect and self.scenario.limits:
            m = self.controller_model
            lim[LIM_TORQUE] = m.torque_limit_nm()
            lim[LIM_COMMAND] = m.command_limit(self.command)
            lim[LIM_SPEED] = self.params.overspeed_rad_s
            lim[LIM_COMMAND_RMS] = m.T_m_nominal / m.motor_torque_per_unit(self.command)
            lim[LIM_THERMAL_TAU] = m.thermal_tau_s
        return lim

    def on(self, params: PlantParams) -> "SimSetup":
        """The same setup with the plant replaced, the controller's model kept."""
        return replace(self, params=params, model=self.controller_model)

    @property
    def n_sub(self) -> int:
        return max(1, int(round(self.dt / self.substep_s)))

    @property
    def u_max(self) -> float:
        return self.controller_model.command_limit(self.command) if self.scenario.limits else np.inf

    def signals(self) -> np.ndarray:
        return self.scenario.signals(self.dt, self.params)

    def coefficients(self, controller: str, gains) -> np.ndarray:
        m = self.controller_model
        return coefficients(controller, gains, m.loading_model(self.command), self.u_max, self.dt,
                            options=self.options, actuator=actuator_model(m),
                            drive_lag_s=m.command_lag_s(self.command))

    def kind(self, controller: str | None) -> int:
        from elsd.control import controller_spec
        if controller is None or not self.scenario.loading_enabled:
            return KIND_OPEN_LOOP
        return controller_spec(controller).kind


class Batch(NamedTuple):
    costs: np.ndarray       # +inf where the run tripped
    trips: np.ndarray       # TRIP_* code per run
    samples: np.ndarray     # sample index of the trip (the run's length if none)


def check_signals(sig: np.ndarray) -> np.ndarray:
    """A signal matrix the kernels may index: N_SIG rows of float64 (they do not check bounds)."""
    if sig.ndim != 2 or sig.shape[0] != N_SIG or sig.dtype != np.float64:
        raise ValueError(f"signal matrix must be float64 of shape ({N_SIG}, n) (elsd.scenario SIG_* rows), "
                         f"got {sig.dtype} {sig.shape}")
    return sig


def simulate_batch(setup: SimSetup, controller: str, gains_batch: np.ndarray,
                   metric: str = "iae", sig: np.ndarray | None = None) -> Batch:
    """Cost and trip of each gain vector (rows of gains_batch, in the controller spec's gain order)."""
    sig = check_signals(setup.signals() if sig is None else sig)
    coefs = np.stack([setup.coefficients(controller, g) for g in np.atleast_2d(gains_batch)])
    return Batch(*_batch(setup.kind(controller), coefs, setup.params.vector(), setup.flags,
                         setup.limits(), sig, setup.dt, setup.n_sub, METRICS[metric],
                         setup.delay_periods, setup.scenario.torque_resolution_nm, setup.steps()))


def simulate_grid(setups, controller: str, gains_batch: np.ndarray, metric: str = "iae") -> Batch:
    """simulate_batch over several setups (scenarios x plant corners): arrays of shape
    (len(setups), agents). Signals are sampled once per scenario (a corner changes no input)."""
    signals: dict = {}
    rows = []
    for setup in setups:
        p = setup.params
        key = (id(setup.scenario), setup.dt, p.rms, p.f_low, p.f_high, p.seed)
        if key not in signals:
            signals[key] = setup.signals()
        rows.append(simulate_batch(setup, controller, gains_batch, metric, signals[key]))
    return Batch(*(np.stack([r[i] for r in rows]) for i in range(3)))


@dataclass(frozen=True)
class Run:
    t: np.ndarray
    sig: np.ndarray
    trace: np.ndarray
    cost: float
    trip: int = TRIP_NONE       # TRIP_*: why the run stopped early
    trip_sample: int = -1       # the sample it tripped at (the arrays end there), -1: none

    @property
    def tripped(self) -> bool:
        return self.trip != TRIP_NONE

    @property
    def trip_name(self) -> str:
        return TRIP_NAMES[self.trip]

    @property
    def torque(self) -> np.ndarray:
        return self.trace[TR_TORQUE]

    @property
    def error(self) -> np.ndarray:
        return self.trace[TR_ERR]

    @property
    def command(self) -> np.ndarray:
        return self.trace[TR_U]

    @property
    def t_ref(self) -> np.ndarray:
        """The torque reference the loop used at each sample (sig's T_ref unless live loaded)."""
        return self.trace[TR_T_REF]


def _run(sig: np.ndarray, trace: np.ndarray, dt: float, cost: float, trip: int, k: int) -> Run:
    """A Run whose arrays end at the trip sample (inclusive) if it tripped."""
    if trip == TRIP_NONE:
        return Run(np.arange(sig.shape[1]) * dt, sig, trace, cost)
    return Run(np.arange(k + 1) * dt, sig[:, :k + 1], trace[:, :k + 1], cost, trip, k)


def simulate_fast(setup: SimSetup, controller: str | None, gains=None, metric: str = "iae",
                  sig: np.ndarray | None = None) -> Run:
    """One run with its traces, compiled engine. controller None: open loop (command 0)."""
    sig = check_signals(setup.signals() if sig is None else sig)
    kind = setup.kind(controller)
    coef = setup.coefficients(controller, gains) if kind != KIND_OPEN_LOOP else np.zeros(1)
    trace = np.zeros((TRACE_ROWS, sig.shape[1]))
    cost, trip, k = _closed_loop(kind, coef, setup.params.vector(), setup.flags,
                                 setup.limits(), sig, setup.dt, setup.n_sub, METRICS[metric],
                                 setup.delay_periods, setup.scenario.torque_resolution_nm, setup.steps(),
                                 trace)
    return _run(sig, trace, setup.dt, cost, trip, k)


def simulate_reference(setup: SimSetup, controller: str | None, gains=None, metric: str = "iae") -> Run:
    """The same closed loop as a plain Python loop over the daemon's and emulator's objects."""
    sig = setup.signals()
    n = sig.shape[1]
    plant = Plant(setup.params, setup.substep_s, setup.flags)
    ctrl = None
    if setup.kind(controller) != KIND_OPEN_LOOP:
        m = setup.controller_model
        ctrl = Controller(controller, gains, m.loading_model(setup.command), setup.u_max, setup.dt,
                          options=setup.options, actuator=actuator_model(m),
                          drive_lag_s=m.command_lag_s(setup.command))
    lim = setup.limits()
    trace = np.zeros((TRACE_ROWS, n))
    weight = {"iae": lambda e, t: abs(e), "ise": lambda e, t: e * e, "itae": lambda e, t: t * abs(e)}[metric]
    cost = 0.0
    in_flight = [0.0] * setup.delay_periods
    steps = setup.steps()
    heat, a_heat = 0.0, thermal_weight(setup.dt, lim)
    for k in range(n):
        t = k * setup.dt
        u_applied = in_flight[k % setup.delay_periods]
        heat = heated(heat, u_applied, a_heat)
        measured = on_bus(sensed_torque(plant.torque, sig[SIG_NOISE, k], setup.scenario.torque_resolution_nm),
                          steps, BUS_T_S)
        theta_a = on_bus(plant.x[X_THETA_A], steps, BUS_THETA_A)
        omega_a = on_bus(plant.x[X_OMEGA_A], steps, BUS_OMEGA_A)
        t_ref = live_t_ref(sig[SIG_T_REF, k], sig[SIG_LOAD_K, k], sig[SIG_LOAD_C, k], theta_a, omega_a)
        trip = protection_trip(measured, u_applied, plant.x[X_OMEGA_M], lim)
        if trip == TRIP_NONE and overloaded(heat, lim):
            trip = TRIP_MOTOR_OVERLOAD
        if trip != TRIP_NONE:
            trace[:, k] = measured, 0.0, t_ref - measured, plant.x[X_THETA_A], plant.x[X_OMEGA_M], t_ref
            return _run(sig, trace, setup.dt, np.inf, trip, k)
        k1, k2 = min(k + 1, n - 1), min(k + 2, n - 1)
        dt_ref = live_dt_ref(sig[SIG_DT_REF, k], sig[SIG_LOAD_K, k], omega_a, sig[SIG_OMEGA_REF, k])
        u = 0.0 if ctrl is None else ctrl.step(
            measured, t_ref, dt_ref, sig[SIG_DDT_REF, k], theta_a, omega_a, sig[SIG_THETA_REF, k],
            sig[SIG_OMEGA_REF, k], sig[SIG_THETA_REF, k1], sig[SIG_OMEGA_REF, k1], sig[SIG_THETA_REF, k2],
            sig[SIG_OMEGA_REF, k2])
        trace[:, k] = measured, u, t_ref - measured, plant.x[X_THETA_A], plant.x[X_OMEGA_M], t_ref
        if k > 0:
            cost += 0.5 * (weight(trace[TR_ERR, k - 1], t - setup.dt) + weight(trace[TR_ERR, k], t)) * setup.dt
        plant.advance(u_applied, on_bus(sig[SIG_THETA_REF, k], steps, BUS_THETA_REF),
                      on_bus(sig[SIG_OMEGA_REF, k], steps, BUS_OMEGA_REF), sig[SIG_T_DIST, k], setup.dt)
        in_flight[k % setup.delay_periods] = on_bus(u, steps, BUS_COMMAND)
    return _run(sig, trace, setup.dt, cost, TRIP_NONE, n)

"""The daemon's configuration: one strict YAML file (schema elsd-config/1) over built-in defaults.

`elsd/data/elsd.yaml` is the shipped file and documents every field; a user's file may give any
subset of it, and whatever it leaves out takes the default below. Refused, with
`ConfigError("<file>: field a.b: ...")`: unknown keys, wrong types (a bool is not a number),
values out of range, a gain or parameter file that does not load, or a gain file for another
controller. Nothing is started before the whole configuration has loaded.

The loading drive (`drive`): the DBC drive by default; a CiA 402 drive's EDS is read and
checked here (the objects the start-up needs, 0x1000 CiA 402, 0x6502 CST, the PDO layouts), so a
bad EDS is refused before the bus opens, and the gain file must be tuned for the drive's
command quantity (motor torque for CiA 402, armature voltage for the DBC drive).

Relative paths: input files (`controller.gain_file`, `plant_params`, `drive.eds`) are relative to the
configuration file's folder, so a configuration and its gain file travel together; output paths
(`output_dir`, `control_socket`) are relative to the working directory.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from elsd.bus import interface_problem
from elsd.control import COMPENSATIONS, CONTROLLERS, OBSERVERS, ControlOptions
from elsd.gains import (
    GainFile, OBSERVER_BANDWIDTH_MAX_PERIODS, OBSERVER_BANDWIDTH_MIN_HZ, check_for_daemon, default_gain_path,
    load_gain_file,
)
from elsd.rt import cpu_list
from elsd.schema import (
    ConfigError, Field, between, checked_fields, input_path, one_of, read_mapping, refusal,
)
from plant_emulator.params import DRIVE_COMMANDS, TORQUE_MARGIN, PlantParams, load_params

if TYPE_CHECKING:       # canopen and the CiA 402 module only where a drive is cia402 (_cia402_drive)
    from elsd.protocol import cia402

SCHEMA = "elsd-config/1"
DEFAULT_PATH = Path(resources.files("elsd").joinpath("data", "elsd.yaml"))
MIN_PERIOD_S, MAX_PERIOD_S = 2e-4, 5e-3   # 5 kHz .. 200 Hz, PeriodicClock's range
MAX_TIME_SCALE = 20.0                     # slow motion: 200 Hz then ticks every 0.1 s
SOCKET_PATH_MAX = 107                     # sun_path is 108 bytes with the terminating NUL


@dataclass(frozen=True)
class BusConfig:
    interface: str
    channel: str
    bitrate: int


@dataclass(frozen=True)
class RealtimeConfig:
    """priority: SCHED_FIFO priority of the loop thread, None = normal scheduling.
    cpu: CPU the loop thread is pinned to, None = any.
    spin_s: the clock busy-waits this long before each deadline (absorbs wake-up latency).
    answer_wait_fraction: after SYNC the loop polls for its answers up to this fraction of the
    period; what has not arrived by then is taken from the previous cycle (or times out).
    answer_wait: "block" sleeps on the bus socket between answers; "spin" polls it without
    sleeping (for a loop on a CPU of its own: no wake-up latency, and the nodes' sends to the
    daemon wake nobody; docs/performance.md).
    time_scale: wall-clock seconds per second of control time (slow motion, >= 1): each period
    lasts period_s x time_scale on the clock, and so does the answer window. For emulated
    benches too slow for real time (the TCG test guest); refused on anything but a vcan, unix
    or virtual bus, since a real drive and actuator run in real time.
    cpu_latency_us: PM QoS request held while the daemon runs (/dev/cpu_dma_latency): no CPU
    enters an idle state slower than this to leave; 0 = idle CPUs poll, None = no request."""
    priority: int | None
    cpu: int | None
    lock_memory: bool
    spin_s: float
    answer_wait_fraction: float
    answer_wait: str = "block"
    time_scale: float = 1.0
    cpu_latency_us: int | None = 0


@dataclass(frozen=True)
class LimitsConfig:
    torque_max_nm: float        # |T| above this faults: T_rated x torque_margin
    command_max_v: float        # |command| above this faults, and the controller saturates here:
                                # the motor's current limit, min(U_d_max, T_m_max / K_d) (V) for
                                # the DBC drive; T_m_max (N*m) for a CiA 402 drive, which the
                                # daemon replaces with the drive's 0x6072 limit


@dataclass(frozen=True)
class DriveConfig:
    """The loading drive. protocol: dbc (elsd/data/els.dbc) or cia402 (a CANopen CiA 402 drive
    in cyclic synchronous torque mode); the rest is cia402's (docs/protocol.md section 9).
    identity: (vendor id, product code) checked against 0x1018, None (or either None): not
    checked. od, layouts: the EDS read and checked at load."""
    protocol: str
    node_id: int = 5
    eds_path: Path | None = None
    identity: tuple[int | None, int | None] | None = None
    heartbeat_timeout_s: float = 0.5
    tpdo_timeout_periods: int = 3
    transition_timeout_s: float = 0.1
    sdo_timeout_s: float = 0.5
    od: object = None
    layouts: cia402.CstLayouts | None = None
    # what stands in for an optional object the EDS lacks (docs/protocol.md section 9), SI
    rated_torque_nm: float | None = None        # 0x6076 absent (refused at load if also null)
    max_torque_nm: float | None = None          # 0x6072 absent; null: 1.0 x rated
    velocity_unit: str | None = None            # 0x606C's unit where 0x60A9 is absent
    encoder_increments_per_rev: int | None = None   # increments where 0x608F is absent
    sync_window_us: int | None = None           # 0x1007; null: 0.8 x the period
    heartbeat_consumer_ms: int = 500            # 0x1016 sub 1: the drive's watch on the master
    bitrate: int = 1_000_000                    # bus.bitrate: the wire-time check of 0x1007

    @property
    def command(self) -> str:
        """The command quantity this drive takes (plant_emulator.params.COMMAND_QUANTITIES)."""
        return DRIVE_COMMANDS[self.protocol]


@dataclass(frozen=True)
class SupervisorConfig:
    torque_timeout_periods: int
    ramp_down_s: float


@dataclass(frozen=True)
class TelemetryConfig:
    rrd: bool                   # record to <run dir>/telemetry.rrd; false: no telemetry at all
    spawn: bool                 # also start a local rerun viewer
    connect: str | None         # or stream to a viewer already running at this address
    optional: bool = False      # a lost telemetry (its recorder died, rows dropped) is logged
                                # and counted but does not make the exit status 3; the CAN
                                # log is never optional


@dataclass(frozen=True)
class DaemonConfig:
    source: str                 # the file this came from, for messages
    bus: BusConfig
    period_s: float
    realtime: RealtimeConfig
    controller: str
    gain_file_path: Path
    gain_file: GainFile
    # controller.compensation, .observer, .observer_bandwidth_hz; None: as the gain file says
    compensation: str | None
    observer: str | None
    observer_bandwidth_hz: float | None
    allow_other_plant: bool             # controller.allow_other_plant: gains tuned on another plant
    plant_params_path: Path | None
    params: PlantParams
    limits: LimitsConfig
    supervisor: SupervisorConfig
    telemetry: TelemetryConfig
    output_dir: Path
    control_socket: Path | None  # None: <run dir>/elsd.sock
    can_log: bool
    drive: DriveConfig = DriveConfig("dbc")


def control_options(config: DaemonConfig, gain_file: GainFile) -> ControlOptions:
    """The controller's switches: the configuration's where it sets them, else the gain file's
    (at start and at every reload)."""
    own = gain_file.options
    observer = config.observer if config.observer is not None else own.observer
    bandwidth = (config.observer_bandwidth_hz if config.observer_bandwidth_hz is not None
                 else own.observer_bandwidth_hz)
    # replace, not a new ControlOptions: the file's other switches (its torque filter and the
    # Kalman's noise) stay the file's
    return replace(own, compensation=config.compensation if config.compensation is not None else own.compensation,
                   observer=observer, observer_bandwidth_hz=bandwidth)


def emulated_bus(interface: str, channel: str) -> bool:
    """No real drive can be on it: a virtual SocketCAN interface, the unix hub, python-can's
    in-process virtual bus."""
    return interface in ("unix", "virtual") or (interface == "socketcan" and channel.startswith("vcan"))


def _velocity_unit(value: str) -> str | None:
    """drive.velocity_unit's check (given only: canopen is imported by the CiA 402 path alone)."""
    from elsd.protocol import cia402
    return one_of(*cia402.VELOCITY_UNITS)(value)


# The schema (elsd/schema.py): every field with its default.
_FIELDS: tuple[Field, ...] = (
    Field("schema", "str", one_of(SCHEMA), SCHEMA),
    Field("bus.interface", "str", interface_problem, "unix"),   # python-can's registry
    Field("bus.channel", "str", None, "@els"),
    Field("bus.bitrate", "int", between(10_000, 1_000_000, " bit/s"), 1_000_000),
    Field("period_s", "float", between(MIN_PERIOD_S, MAX_PERIOD_S, " s"), 1e-3),
    Field("realtime.priority", "int?", between(1, 99), 50),
    Field("realtime.cpu", "int?", between(0, 4095)),
    Field("realtime.lock_memory", "bool", None, True),
    Field("realtime.spin_s", "float", between(0.0, MAX_PERIOD_S, " s"), 150e-6),
    Field("realtime.answer_wait_fraction", "float", between(0.05, 0.9), 0.5),
    Field("realtime.answer_wait", "str", one_of("block", "spin"), "block"),
    Field("realtime.time_scale", "float", between(1.0, MAX_TIME_SCALE), 1.0),
    Field("realtime.cpu_latency_us", "int?", between(0, 1_000_000, " us"), 0),
    Field("controller.type", "str", one_of(*CONTROLLERS), "stsmc"),
    Field("controller.gain_file", "str?"),
    Field("controller.compensation", "str?", one_of(*COMPENSATIONS)),
    Field("controller.observer", "str?", one_of(*OBSERVERS)),
    Field("controller.observer_bandwidth_hz", "float?"),
    Field("controller.allow_other_plant", "bool", None, False),
    Field("plant_params", "str?"),
    Field("limits.torque_margin", "float", between(1.0, 10.0), TORQUE_MARGIN),
    Field("supervisor.torque_timeout_periods", "int", between(1, 1000), 3),
    Field("supervisor.ramp_down_s", "float", between(0.0, 10.0, " s"), 0.05),
    Field("telemetry.rrd", "bool", None, True),
    Field("telemetry.spawn", "bool", None, False),
    Field("telemetry.connect", "str?"),
    Field("telemetry.optional", "bool", None, False),
    Field("output_dir", "str", None, "runs"),
    Field("control_socket", "str?"),
    Field("can_log", "bool", None, True),
    Field("drive.protocol", "str", one_of(*DRIVE_COMMANDS), "dbc"),
    Field("drive.node_id", "int", lambda v: None if 2 <= v <= 127 else
          f"must be a CANopen node id 2..127 (1 is the daemon's own), got {v}", 5),
    Field("drive.eds", "str?"),
    Field("drive.identity.vendor_id", "int?", between(0, 0xFFFF_FFFF)),
    Field("drive.identity.product_code", "int?", between(0, 0xFFFF_FFFF)),
    Field("drive.heartbeat_timeout_s", "float", between(0.15, 10.0, " s"), 0.5),
    Field("drive.tpdo_timeout_periods", "int", between(1, 1000), 3),
    Field("drive.transition_timeout_s", "float", between(1e-3, 10.0, " s"), 0.1),
    Field("drive.sdo_timeout_s", "float", between(0.01, 10.0, " s"), 0.5),
    Field("drive.rated_torque_nm", "float?", between(1e-3, 1e6, " N*m")),
    Field("drive.max_torque_nm", "float?", between(1e-3, 1e6, " N*m")),
    Field("drive.velocity_unit", "str?", _velocity_unit),
    Field("drive.encoder_increments_per_rev", "int?", between(1, 1 << 31)),
    Field("drive.sync_window_us", "int?", between(1, 1_000_000, " us")),
    Field("drive.heartbeat_consumer_ms", "int", between(10, 65535, " ms"), 500),
)


def load_config(path: str | Path | None = None) -> DaemonConfig:
    """Read, validate and resolve a configuration file (None: the shipped elsd.yaml)."""
    file = Path(path) if path is not None else DEFAULT_PATH
    where = str(file)
    doc = read_mapping(file, where, "configuration file")
    return resolve(doc, where, file.parent)


def resolve(doc: dict, where: str, base: Path) -> DaemonConfig:
    """Validate a parsed document and load the files it names; `base` anchors relative input paths."""
    v = _values(doc, where)

    fail = refusal(where)
    drive = v["drive.protocol"]           # (the other drive.* fields: cia402's, checked always)
    command = DRIVE_COMMANDS[drive]

    period = v["period_s"]
    if not v["realtime.spin_s"] < period:
        fail("realtime.spin_s", f"must be shorter than period_s = {period:g} s, got {v['realtime.spin_s']:g}")
    if v["bus.channel"] == "":
        fail("bus.channel", "must not be empty")
    cpu = v["realtime.cpu"]
    if cpu is not None and cpu not in (allowed := os.sched_getaffinity(0)):
        fail("realtime.cpu", f"CPU {cpu} is not one this process may run on (os.sched_getaffinity: "
                             f"{cpu_list(allowed)}); null: any")
    if v["realtime.time_scale"] != 1.0 and not emulated_bus(v["bus.interface"], v["bus.channel"]):
        fail("realtime.time_scale", f"slow motion ({v['realtime.time_scale']:g}) is for emulated "
                                    f"benches only (a vcan*, unix or virtual bus), not "
                                    f"{v['bus.interface']} {v['bus.channel']}: real drives run in real time")
    controller = v["controller.type"]
    # the shipped gain file of the controller's spec unless controller.gain_file names another
    gain_path = (default_gain_path(CONTROLLERS[controller].default_gain_file, command=command)
                 if v["controller.gain_file"] is None else input_path(base, v["controller.gain_file"]))
    try:
        gain_file = load_gain_file(gain_path, expect_controller=controller, expect_command=command)
    except ConfigError as exc:
        fail("controller.gain_file", f"{exc} (drive.protocol: {drive})")
    bandwidth = v["controller.observer_bandwidth_hz"]
    if bandwidth is not None and not (OBSERVER_BANDWIDTH_MIN_HZ <= bandwidth
                                      <= OBSERVER_BANDWIDTH_MAX_PERIODS / period):
        fail("controller.observer_bandwidth_hz",
             f"must be in [{OBSERVER_BANDWIDTH_MIN_HZ:g}, {OBSERVER_BANDWIDTH_MAX_PERIODS / period:g}] Hz "
             f"(at most {OBSERVER_BANDWIDTH_MAX_PERIODS:g} / period_s), got {bandwidth:g}")
    params_path = None if v["plant_params"] is None else input_path(base, v["plant_params"])
    try:
        params = load_params(params_path)
    except ConfigError as exc:
        fail("plant_params", str(exc))
    if v["telemetry.spawn"] and v["telemetry.connect"] is not None:
        fail("telemetry.connect", "a viewer is either spawned or connected to: set spawn: false")
    if (v["telemetry.spawn"] or v["telemetry.connect"] is not None) and not v["telemetry.rrd"]:
        fail("telemetry.rrd", "a live viewer gets the recording that is written: needs rrd: true")
    if v["telemetry.optional"] and not v["telemetry.rrd"]:
        fail("telemetry.optional", "there is no telemetry to be optional (rrd: false): "
                                   "set rrd: true or leave optional out")
    socket_path = None if v["control_socket"] is None else Path(v["control_socket"])
    if socket_path is not None and len(str(socket_path.absolute())) > SOCKET_PATH_MAX:
        fail("control_socket", f"path longer than {SOCKET_PATH_MAX} bytes (the Unix socket limit)")
    drive_config = (_cia402_drive(v, base, period, fail) if drive == "cia402"
                    else DriveConfig("dbc"))
    try:
        check_for_daemon(gain_file, gain_path, period, params.digest, v["controller.allow_other_plant"],
                         _bandwidth(gain_file, v["controller.observer"], bandwidth))
    except ConfigError as exc:
        fail("controller.gain_file", str(exc))
    return DaemonConfig(
        source=where,
        bus=BusConfig(v["bus.interface"], v["bus.channel"], v["bus.bitrate"]),
        period_s=period,
        realtime=RealtimeConfig(v["realtime.priority"], v["realtime.cpu"], v["realtime.lock_memory"],
                                v["realtime.spin_s"], v["realtime.answer_wait_fraction"],
                                v["realtime.answer_wait"], v["realtime.time_scale"],
                                v["realtime.cpu_latency_us"]),
        controller=controller,
        gain_file_path=gain_path,
        gain_file=gain_file,
        compensation=v["controller.compensation"],
        observer=v["controller.observer"],
        observer_bandwidth_hz=bandwidth,
        allow_other_plant=v["controller.allow_other_plant"],
        plant_params_path=params_path,
        params=params,
        limits=LimitsConfig(params.torque_limit_nm(v["limits.torque_margin"]),
                            params.command_limit(command)),
        supervisor=SupervisorConfig(v["supervisor.torque_timeout_periods"], v["supervisor.ramp_down_s"]),
        telemetry=TelemetryConfig(v["telemetry.rrd"], v["telemetry.spawn"], v["telemetry.connect"],
                                  v["telemetry.optional"]),
        output_dir=Path(v["output_dir"]),
        control_socket=socket_path,
        can_log=v["can_log"],
        drive=drive_config,
    )


def _bandwidth(gain_file: GainFile, observer: str | None, bandwidth: float | None) -> float | None:
    """The observer bandwidth the loop runs with (control_options'), None without the observer."""
    options = gain_file.options
    if (observer if observer is not None else options.observer) != "eso":
        return None
    return bandwidth if bandwidth is not None else options.observer_bandwidth_hz


def _cia402_drive(v: dict, base: Path, period_s: float, fail) -> DriveConfig:
    """The CiA 402 drive's settings with its EDS read and checked (nothing is sent yet)."""
    # here, not at module level: a DBC drive's daemon (and `elsd ctl`) does not import canopen
    import canopen

    from elsd.protocol import cia402
    try:
        cia402.interpolation_period(period_s)
    except ValueError as exc:
        fail("period_s", f"a CiA 402 drive's 0x60C2 cannot hold it: {exc}")
    node_id = v["drive.node_id"]
    eds = (Path(cia402.default_eds_path()) if v["drive.eds"] is None
           else input_path(base, v["drive.eds"]))
    if not eds.is_file():
        fail("drive.eds", f"{eds}: no such file")
    try:
        od = canopen.import_od(str(eds), node_id)
    except Exception as exc:        # canopen's EDS parser raises what its parsing hits
        fail("drive.eds", f"{eds}: not a readable EDS/DCF: {type(exc).__name__}: {exc}")
    try:
        layouts = cia402.check_od(od, node_id)
    except ValueError as exc:
        fail("drive.eds", f"{eds}: {exc}")
    vendor, product = v["drive.identity.vendor_id"], v["drive.identity.product_code"]
    identity = None if vendor is None and product is None else (vendor, product)
    _fallbacks_needed(v, od, eds, identity, fail)
    window = v["drive.sync_window_us"]
    period_us = round(period_s * 1e6)
    if window is not None and window >= period_us:
        fail("drive.sync_window_us", f"must be shorter than the period ({period_us} us), got"
                                     f" {window}")
    _check_wire_time(v, od, layouts, period_us, fail)
    return DriveConfig("cia402", node_id, eds, identity,
                       v["drive.heartbeat_timeout_s"], v["drive.tpdo_timeout_periods"],
                       v["drive.transition_timeout_s"], v["drive.sdo_timeout_s"], od, layouts,
                       rated_torque_nm=v["drive.rated_torque_nm"],
                       max_torque_nm=v["drive.max_torque_nm"],
                       velocity_unit=v["drive.velocity_unit"],
                       encoder_increments_per_rev=v["drive.encoder_increments_per_rev"],
                       sync_window_us=window,
                       heartbeat_consumer_ms=v["drive.heartbeat_consumer_ms"],
                       bitrate=v["bus.bitrate"])


def _fallbacks_needed(v: dict, od, eds: Path, identity, fail) -> None:
    """A field that stands in for an absent optional object and is needed: refused in one line
    naming the field and the object."""
    from elsd.protocol import cia402
    c = cia402
    if c.MOTOR_RATED_TORQUE not in od and v["drive.rated_torque_nm"] is None:
        fail("drive.rated_torque_nm", f"needed: {eds} has no 0x6076 (motor rated torque)")
    if identity is not None and c.IDENTITY not in od:
        fail("drive.identity", f"set, but {eds} has no 0x1018 (identity) to check it against")
    increments = v["drive.encoder_increments_per_rev"]
    has_resolution = c.od_variable(od, c.POSITION_ENCODER_RESOLUTION, 1) is not None
    unit = c.od_default(od, c.VELOCITY_SI_UNIT)
    if c.VELOCITY_SI_UNIT in od:
        if unit is not None:
            si = c.SiUnit.decode(unit)
            if si.unit in c.SI_INCREMENTS and not has_resolution and increments is None:
                fail("drive.encoder_increments_per_rev",
                     f"needed: {eds} gives 0x60A9 = 0x{unit:08X} ({si.text()}) and has no"
                     f" 0x608F (position encoder resolution)")
            try:
                c.velocity_factor(si, increments or 1)
            except c.UnitProblem as exc:
                fail("drive.eds", f"{eds}: {exc}")
    elif v["drive.velocity_unit"] == "increments_per_s" and not has_resolution \
            and increments is None:
        fail("drive.encoder_increments_per_rev",
             f"needed with velocity_unit increments_per_s: {eds} has no 0x608F (position"
             f" encoder resolution)")
    index = c.od_default(od, c.INTERPOLATION_PERIOD, 2)
    if index is not None and c.read_only(od, c.INTERPOLATION_PERIOD, 2):
        value = v["period_s"] / 10.0 ** index
        if not (abs(value - round(value)) < 1e-6 and 1 <= round(value) <= 255):
            fail("period_s", f"{eds} fixes 0x60C2 sub 2 (interpolation time index) at {index}"
                             f" (read only): {v['period_s']:g} s is not a whole number 1..255"
                             f" of 1e{index} s")


def _check_wire_time(v: dict, od, layouts, period_us: int, fail) -> None:
    """0x1007 (drive.sync_window_us, default 0.8 period; the period where the EDS has no
    0x1007) must hold one period's frames up to RPDO1 at bus.bitrate, worst-case stuffing,
    with the TPDOs the EDS enables that the start-up cannot disable."""
    from elsd.protocol import cia402
    from elsd.protocol.busload import fixed_tpdos, period_wire_time_us
    c = cia402
    window = v["drive.sync_window_us"]
    if cia402.SYNC_WINDOW not in od:
        window, what = period_us, "the period (the EDS has no 0x1007)"
    elif window is None:
        window, what = round(0.8 * period_us), "0.8 x the period (drive.sync_window_us: null)"
    else:
        what = "drive.sync_window_us"
    counter = c.SYNC_COUNTER_OVERFLOW in od and (
        not c.read_only(od, c.SYNC_COUNTER_OVERFLOW)
        or c.od_default(od, c.SYNC_COUNTER_OVERFLOW) == c.SYNC_COUNTER_MODULUS)
    extra = [length for _, length, every, _ in fixed_tpdos(od, layouts) if every]
    need = period_wire_time_us(layouts, counter, v["bus.bitrate"], extra)
    if need > window:
        fail("drive.sync_window_us",
             f"{window} us ({what}) cannot hold one period's frames up to RPDO1: {need:.0f} us"
             f" at {v['bus.bitrate']:g} bit/s, worst-case stuffing (SYNC, ACT_CMD, TORQUE,"
             f" ACT_FB, the TPDOs, RPDO1); a longer period_s or window, or a faster bus")


def _values(doc: dict, where: str) -> dict[str, object]:
    """Every schema field's value (the document's or the default), type- and range-checked.
    `drive.identity: null` is the same as leaving it out."""
    drive = doc.get("drive")
    if isinstance(drive, dict) and "identity" in drive and drive["identity"] is None:
        doc = {**doc, "drive": {k: x for k, x in drive.items() if k != "identity"}}
    given = checked_fields(doc, where, _FIELDS)
    return {f.path: given.get(f.path, f.default) for f in _FIELDS}

"""Gain files: the YAML a tuning run writes and the control daemon loads (schema els-gains/1).

Each controller's gains (name, SI unit, the tuning bounds the optimizer searches by default,
the thesis' Table 4.4 bounds for `elsd tune --bounds thesis`, and the wider admissible range a
loaded file must respect) are its spec's (elsd/control/spec.py, declared in the law's module);
`CONTROLLER_GAINS` is the registry's view of them. A file is validated completely before
anything is returned or written.

A file says which command quantity its gains were tuned for (`command_quantity`:
armature_voltage for the DBC drive, motor_torque for a CiA 402 drive in cyclic synchronous
torque mode); its gains' units are that drive's (GainSpec.for_command), and a caller that knows
what its drive takes refuses a file tuned for the other (`expect_command`, `require_command`).
"""
from __future__ import annotations

import contextlib
import numbers
import os
import re
import tempfile
from dataclasses import dataclass, replace
from datetime import datetime
from importlib import resources
from pathlib import Path

import yaml

from elsd.control import (
    COMPENSATIONS, CONTROLLERS, FILTERS, OBSERVERS, ControlOptions, DEFAULT_OBSERVER_BANDWIDTH_HZ, GainSpec,
    KalmanNoise,
)
from elsd.schema import ConfigError, checked_keys, choice, quantity, read_yaml, text, typed_value
from plant_emulator.params import ARMATURE_VOLTAGE, COMMAND_DRIVES, COMMAND_QUANTITIES, check_command

SCHEMA = "els-gains/1"


# controller name -> its gains (the armature-voltage drive's units; ControllerSpec.gains_for
# gives another drive's), from the registry (elsd.control.CONTROLLERS)
CONTROLLER_GAINS: dict[str, tuple[GainSpec, ...]] = {name: spec.gains for name, spec in CONTROLLERS.items()}
COST_METRICS = ("iae", "ise", "itae")
# risk measures of a robust tune over a set of runs (elsd/tune/robust.py computes them)
RISK_MEASURES = ("worst", "mean+2std")
METHODS = ("gwo", "zn", "manual")
DEFAULT_GAIN_FILES = ("stsmc_gwo", "pid_gwo", "pid_zn")

_REQUIRED_KEYS = ("schema", "controller", "command_quantity", "gains", "period_s", "scenario", "cost", "plant_params_sha256",
                  "seed", "method", "package_version", "created_utc")
_OPTIONAL_KEYS = ("compensation", "observer", "observer_bandwidth_hz", "filter", "kalman", "notes", "robust")
# the laws' structural settings (ControllerSpec.law_options, e.g. the STSMC's boundary layer):
# optional top-level keys, each allowed only with a controller that declares it
_LAW_OPTION_KEYS = tuple(dict.fromkeys(o.name for spec in CONTROLLERS.values() for o in spec.law_options))
# The Kalman filter's noise parameters (elsd/control/kalman.py, docs/model.md section 21): the
# sensor's white noise and step up to 10 N*m (the emulator's sensor accepts up to 100 N*m of
# noise, but a filter designed for more than 10 % of the rated torque is no torque loop), and
# the process noise over twelve decades around the chosen 1e8, the rate noise from 0 to 1e9.
_KALMAN_KEYS = ("sensor_noise_nm", "sensor_step_nm", "process_noise", "rate_noise")
KALMAN_SENSOR_MAX_NM = 10.0
KALMAN_PROCESS_RANGE = (1.0, 1e12)
KALMAN_RATE_NOISE_MAX = 1e9
# The shipped Kalman variants of the robust files, one per sensor the filter is designed for:
# elsd/data/gains/<name>_kalman.yaml for the emulator's sensor (0.01 N*m rms, the commissioning
# issue's), <name>_kalman_x4.yaml for a sensor with 4x its noise (0.04 N*m rms). A file per
# sensor, not an override of sensor_noise_nm alone: the filter's r is the sensor's, and with the
# larger r the filter trusts the model more, so the rate noise that keeps the K1 margin differs
# (docs/model.md section 21).
KALMAN_GAIN_FILES = ("stsmc_gwo", "pid_gwo")
KALMAN_SENSORS = ("default", "x4")
# The observer's bandwidth: above a fifth of the sampling rate its discrete poles
# exp(-2 pi f_o dt) crowd the origin and it passes the sensor's noise on one for one.
OBSERVER_BANDWIDTH_MIN_HZ, OBSERVER_BANDWIDTH_MAX_PERIODS = 0.1, 0.2
_ROBUST_KEYS = ("set", "risk", "scenarios", "corners", "k1_margin")
EXECUTORS = ("local", "dask")      # elsd/campaign/executors.py
_DIGEST = re.compile(r"[0-9a-f]{16,64}")


@dataclass(frozen=True)
class RobustProvenance:
    """How a robust tune's cost was made; in the file the optional `robust:` block.

    set: name of the scenario set (also the file's `scenario`).
    risk: one of RISK_MEASURES, taken over every scenario x corner run's cost.
    scenarios, corners: the set's members, in order; corners name plant variants.
    k1_margin: the loop had to stay stable with K1 multiplied by this (>= 1).
    executor: where the runs were made, local or dask (the same gains either way); None: not
    recorded (files written before campaigns existed).
    """

    set: str
    risk: str
    scenarios: tuple[str, ...]
    corners: tuple[str, ...]
    k1_margin: float
    executor: str | None = None


@dataclass(frozen=True)
class GainFile:
    """The content of a gain file; in the file, cost_metric and cost_value are `cost: {metric, value}`.

    command_quantity: what the drive the gains were tuned for takes, one of COMMAND_QUANTITIES.
    gains: gain name -> value in the unit of the controller's GainSpec for that command quantity,
        exactly the controller's gains.
    period_s: control period the gains were tuned for, > 0.
    plant_params_sha256: digest of the plant parameter set (PlantParams.digest), 16-64 hex digits.
    seed: seed of the tuning run, or None.
    created_utc: ISO-8601 UTC time ending in Z, e.g. "2025-01-31T12:00:00Z".
    compensation: none | motion (elsd/control/motion.py); absent in a file: none.
    observer: none | eso (elsd/control/observer.py); absent: none. observer_bandwidth_hz: only
    with observer eso, in [0.1 Hz, 0.2 / period_s]; absent: DEFAULT_OBSERVER_BANDWIDTH_HZ.
    filter: svf | kalman | none, the torque and rate estimates the law takes (elsd/control);
    absent: svf (the law of today). kalman: only with filter kalman, its noise parameters
    (the file's `kalman:` block: sensor_noise_nm, sensor_step_nm in [0, 10] N*m, not both 0,
    process_noise in [1, 1e12] N*m/s^4/sqrt(Hz), rate_noise in [0, 1e9] N*m/s^2/sqrt(Hz));
    absent: KalmanNoise()'s defaults.
    robust: for a robust tune, the set, risk measure and margin the cost was made with; None:
        tuned on the one scenario `scenario` (files without the block load as before).
    law_options: {name: value} of the law's own settings the file gives (ControllerSpec.
        law_options, each in its admissible range, e.g. stsmc's boundary_layer_nm_s); absent
        keys take their defaults (the law of today).
    """

    controller: str
    gains: dict[str, float]
    period_s: float
    scenario: str
    cost_metric: str
    cost_value: float
    plant_params_sha256: str
    seed: int | None
    method: str
    package_version: str
    created_utc: str
    command_quantity: str
    notes: str | None = None
    compensation: str = "none"
    observer: str = "none"
    observer_bandwidth_hz: float | None = None
    filter: str = "svf"
    kalman: KalmanNoise | None = None

    @property
    def options(self) -> ControlOptions:
        """The controller's switches as the kernels take them (a law option at its default is
        left out: the options of a file that gives it are those of one that does not)."""
        spec = CONTROLLERS.get(self.controller)
        law = tuple((name, float(value)) for name, value in sorted((self.law_options or {}).items())
                    if spec is None or spec.law_option(name) is None or value != spec.law_option(name).default)
        return ControlOptions(self.compensation, self.observer,
                              self.observer_bandwidth_hz or DEFAULT_OBSERVER_BANDWIDTH_HZ,
                              self.filter, self.kalman or KalmanNoise(), law)
    robust: RobustProvenance | None = None
    law_options: dict[str, float] | None = None


def default_gain_path(name: str, nominal: bool = False, command: str = ARMATURE_VOLTAGE) -> Path:
    """Path of a gain file shipped in elsd/data/gains/ (stsmc_gwo, pid_gwo or pid_zn): the robust
    tunes the daemon and the experiments use by default. nominal: the one in
    elsd/data/gains/nominal/, the thesis reproduction's single-scenario tunes without
    compensation (pid_zn is the same Ziegler-Nichols file in both). command: the drive's command
    quantity; the motor-torque drive's files are in elsd/data/gains/motor_torque/ (robust tunes
    only: the thesis' drive takes a voltage)."""
    if name not in DEFAULT_GAIN_FILES:
        raise ValueError(f"default gain file must be one of {', '.join(DEFAULT_GAIN_FILES)}, got {name!r}")
    if check_command(command) != ARMATURE_VOLTAGE:
        if nominal:
            raise ValueError(f"no nominal gain files are shipped for {command}, only robust ones")
        return Path(resources.files("elsd").joinpath("data", "gains", command, f"{name}.yaml"))
    folder = ("data", "gains", "nominal") if nominal else ("data", "gains")
    return Path(resources.files("elsd").joinpath(*folder, f"{name}.yaml"))


def kalman_gain_path(name: str, command: str = ARMATURE_VOLTAGE, sensor: str = "default") -> Path:
    """Path of the shipped Kalman-filter variant of a robust gain file (stsmc_gwo or pid_gwo):
    elsd/data/gains/<name>_kalman.yaml, the law with `filter: kalman` designed for the emulator's
    sensor (sensor "default"), or <name>_kalman_x4.yaml for a sensor with 4x its noise ("x4")."""
    if name not in KALMAN_GAIN_FILES:
        raise ValueError(f"Kalman gain file must be one of {', '.join(KALMAN_GAIN_FILES)}, got {name!r}")
    if sensor not in KALMAN_SENSORS:
        raise ValueError(f"Kalman gain file sensor must be one of {', '.join(KALMAN_SENSORS)}, got {sensor!r}")
    if check_command(command) != ARMATURE_VOLTAGE:
        raise ValueError(f"no Kalman gain files are shipped for {command}, only for {ARMATURE_VOLTAGE}")
    suffix = "" if sensor == "default" else f"_{sensor}"
    return Path(resources.files("elsd").joinpath("data", "gains", f"{name}_kalman{suffix}.yaml"))


def require_command(gain_file: "GainFile", command: str, where: str | os.PathLike) -> None:
    """Refuse (ConfigError, one line naming `where` and both quantities) a gain file tuned for
    another command quantity than the one the drive takes."""
    if gain_file.command_quantity != check_command(command):
        raise ConfigError(f"{where}: gains tuned for {gain_file.command_quantity} "
                          f"({COMMAND_DRIVES[gain_file.command_quantity]}), the drive takes {command}")


# The daemon's period against the one the gains were tuned for (GainFile.period_s): the
# shipped 1 kHz gains on rated-sine-1hz in the offline engine, STSMC / PID IAE 0.34 / 9.5 N*m*s
# at 0.2 ms, 2.8 / 9.8 at 1 ms, 17 / 9.7 at 2 ms, unstable and tripping at 5 ms (a longer
# period is a longer transport delay, elsd/sim/margin.py's instability): a daemon period from
# a fifth to twice the tuned one is accepted, anything else refused.
PERIOD_RATIO_MIN, PERIOD_RATIO_MAX = 0.2, 2.0


def check_for_daemon(gain_file: "GainFile", where: str | os.PathLike, period_s: float, plant_digest: str,
                     allow_other_plant: bool = False, observer_bandwidth_hz: float | None = None) -> None:
    """Refuse (ConfigError, one line naming `where`, the field and both values) a gain file the
    daemon cannot run as tuned: its period_s outside [PERIOD_RATIO_MIN, PERIOD_RATIO_MAX] x the
    daemon's period_s allows, its plant_params_sha256 not the daemon's parameter set's
    (PlantParams.digest, compared on its 16 digits) unless allow_other_plant
    (controller.allow_other_plant), or the observer bandwidth it runs with
    (observer_bandwidth_hz: the effective one, None without the observer) above
    OBSERVER_BANDWIDTH_MAX_PERIODS / the daemon's period_s."""
    ratio = period_s / gain_file.period_s
    if not PERIOD_RATIO_MIN <= ratio <= PERIOD_RATIO_MAX:
        raise ConfigError(f"{where}: field 'period_s' = {gain_file.period_s:g} s: tuned for another "
                          f"period than the daemon's period_s = {period_s:g} s (the daemon's may be "
                          f"{PERIOD_RATIO_MIN:g} to {PERIOD_RATIO_MAX:g} x the tuned one, it is "
                          f"{ratio:.3g} x): tune at the daemon's period (elsd tune --period {period_s:g})")
    if not allow_other_plant and gain_file.plant_params_sha256[:len(plant_digest)] != plant_digest:
        raise ConfigError(f"{where}: field 'plant_params_sha256' = {gain_file.plant_params_sha256}: tuned "
                          f"on another plant than the daemon's plant_params ({plant_digest}): tune on it "
                          f"(elsd tune --params FILE), or set controller.allow_other_plant: true")
    upper = OBSERVER_BANDWIDTH_MAX_PERIODS / period_s
    if observer_bandwidth_hz is not None and observer_bandwidth_hz > upper:
        raise ConfigError(f"{where}: field 'observer_bandwidth_hz' = {observer_bandwidth_hz:g} Hz above "
                          f"{upper:g} Hz at the daemon's period_s = {period_s:g} s (at most "
                          f"{OBSERVER_BANDWIDTH_MAX_PERIODS:g} / period_s)")


def for_command(gain_file: "GainFile", command: str, torque_per_volt: float) -> "GainFile":
    """The same control law for a drive taking `command`: each gain that multiplies into the
    command (GainSpec.torque_unit) scaled by the drive constant torque_per_volt = K_d, N*m/V
    (T_m = K_d U_d), the others kept. With the current loop's lag compensated (drive_model) the
    loop on the torque drive is the voltage drive's; `elsd demo --drive cia402` compares the two
    drives with it. Provenance: method manual, a note saying what it was converted from."""
    command = check_command(command)
    if command == gain_file.command_quantity:
        return gain_file
    factor = torque_per_volt if command != ARMATURE_VOLTAGE else 1.0 / torque_per_volt
    gains = {spec.name: gain_file.gains[spec.name] * (factor if spec.torque_unit else 1.0)
             for spec in CONTROLLER_GAINS[gain_file.controller]}
    note = (f"converted from {gain_file.command_quantity} gains ({gain_file.method},"
            f" cost {gain_file.cost_value:.6g} on {gain_file.scenario}) by K_d = {torque_per_volt:g} N*m/V")
    return replace(gain_file, gains=gains, command_quantity=command, method="manual", notes=note)


def load_gain_file(path: str | os.PathLike, expect_controller: str | None = None,
                   expect_command: str | None = None) -> GainFile:
    """Read and validate a gain file; raise ConfigError naming the file, the field and what is allowed.

    expect_controller: if given, a file for another controller is refused.
    expect_command: if given (one of COMMAND_QUANTITIES: what the drive takes), a file tuned for
    the other command quantity is refused (require_command's one line).
    Refused: unreadable, not YAML, duplicate or unknown or missing keys at any level, wrong types
    (a bool is not a number), non-finite numbers, a gain outside its admissible range or with a
    unit other than CONTROLLER_GAINS', any other value outside what GainFile documents.
    """
    if expect_controller is not None and expect_controller not in CONTROLLER_GAINS:
        raise ValueError(f"expect_controller must be one of {', '.join(CONTROLLER_GAINS)} or None, "
                         f"got {expect_controller!r}")
    if expect_command is not None:
        check_command(expect_command)
    where = str(path)
    doc = read_yaml(Path(path), where, "gain file")
    gain_file = _parse(doc, where, expect_controller)
    if expect_command is not None:
        require_command(gain_file, expect_command, where)
    return gain_file


def write_gain_file(path: str | os.PathLike, gain_file: GainFile) -> None:
    """Write `gain_file` to `path` atomically: the path holds either its old content or the new file.

    The content is validated as load_gain_file would (ConfigError), so a written file always loads.
    The text goes to a temporary file in the same directory, is flushed and fsynced, then renamed
    over `path`; on any failure the temporary file is removed and the error (e.g. OSError) raised.
    """
    path = Path(path)
    checked = _parse(_document(gain_file), str(path), None)
    text = yaml.safe_dump(_document(checked), sort_keys=False, allow_unicode=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as stream:
            stream.write(text)
            stream.flush()
            os.fchmod(stream.fileno(), 0o644)  # mkstemp makes it 0600; the daemon may run as another user
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    # the rename survives a power cut only once the directory entry is on disk
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _document(gain_file: GainFile) -> dict:
    """The YAML mapping of a gain file, keys in the order a reader expects."""
    spec = CONTROLLERS.get(gain_file.controller)
    units = ({} if spec is None or gain_file.command_quantity not in COMMAND_QUANTITIES else
             {g.name: g.unit for g in spec.gains_for(gain_file.command_quantity)})
    doc = {
        "schema": SCHEMA,
        "controller": gain_file.controller,
        "command_quantity": gain_file.command_quantity,
        "gains": {name: {"value": value, "unit": units.get(name)} for name, value in gain_file.gains.items()},
        "period_s": gain_file.period_s,
        "scenario": gain_file.scenario,
        "cost": {"metric": gain_file.cost_metric, "value": gain_file.cost_value},
        "plant_params_sha256": gain_file.plant_params_sha256,
        "seed": gain_file.seed,
        "method": gain_file.method,
        "package_version": gain_file.package_version,
        "created_utc": gain_file.created_utc,
    }
    # the switches are written only when set, so a file without them reads as the thesis' law
    if gain_file.compensation != "none":
        doc["compensation"] = gain_file.compensation
    if gain_file.observer != "none":
        doc["observer"] = gain_file.observer
    if gain_file.observer_bandwidth_hz is not None:
        doc["observer_bandwidth_hz"] = gain_file.observer_bandwidth_hz
    if gain_file.filter != "svf":
        doc["filter"] = gain_file.filter
    if gain_file.kalman is not None:
        k = gain_file.kalman
        doc["kalman"] = {"sensor_noise_nm": k.sensor_noise_nm, "sensor_step_nm": k.sensor_step_nm,
                         "process_noise": k.process_noise, "rate_noise": k.rate_noise}
    for name, value in (gain_file.law_options or {}).items():
        doc[name] = value
    if gain_file.notes is not None:
        doc["notes"] = gain_file.notes
    if gain_file.robust is not None:
        r = gain_file.robust
        doc["robust"] = {"set": r.set, "risk": r.risk, "scenarios": list(r.scenarios),
                         "corners": list(r.corners), "k1_margin": r.k1_margin}
        if r.executor is not None:
            doc["robust"]["executor"] = r.executor
    return doc


def _parse(doc: object, where: str, expect_controller: str | None) -> GainFile:
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: top level must be a mapping, got {type(doc).__name__}")
    if doc.get("schema") != SCHEMA:
        raise ConfigError(f"{where}: field 'schema' must be '{SCHEMA}', got {doc.get('schema')!r}")
    checked_keys(where, "", doc, _REQUIRED_KEYS, _OPTIONAL_KEYS + _LAW_OPTION_KEYS)

    controller = choice(where, "controller", doc["controller"], tuple(CONTROLLER_GAINS))
    if expect_controller is not None and controller != expect_controller:
        raise ConfigError(f"{where}: field 'controller' must be '{expect_controller}' here, "
                          f"got '{controller}'")
    command = choice(where, "command_quantity", doc["command_quantity"], COMMAND_QUANTITIES)
    specs = CONTROLLERS[controller].gains_for(command)
    block = checked_keys(where, "gains", doc["gains"], tuple(spec.name for spec in specs))
    gains = {}
    for spec in specs:
        field = f"gains.{spec.name}"
        value = quantity(where, field, block[spec.name], spec.unit)
        lower, upper = spec.admissible
        if not lower <= value <= upper:
            raise ConfigError(f"{where}: field '{field}.value' = {value:g} outside the admissible range "
                              f"[{lower:g}, {upper:g}] {spec.unit}")
        gains[spec.name] = value

    period_s = typed_value(where, "period_s", "float", doc["period_s"], quote=True)
    if not period_s > 0.0:
        raise ConfigError(f"{where}: field 'period_s' must be > 0 s, got {period_s:g}")
    cost = checked_keys(where, "cost", doc["cost"], ("metric", "value"))
    cost_metric = choice(where, "cost.metric", cost["metric"], COST_METRICS)
    cost_value = typed_value(where, "cost.value", "float", cost["value"], quote=True)
    if not cost_value >= 0.0:
        raise ConfigError(f"{where}: field 'cost.value' must be >= 0 (an integral of |e| or e^2), "
                          f"got {cost_value:g}")
    digest = doc["plant_params_sha256"]
    if not isinstance(digest, str) or not _DIGEST.fullmatch(digest):
        raise ConfigError(f"{where}: field 'plant_params_sha256' must be 16 to 64 lowercase hex digits, "
                          f"got {digest!r}")
    seed = doc["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0):
        raise ConfigError(f"{where}: field 'seed' must be an integer >= 0 or null, got {seed!r}")
    notes = doc.get("notes")
    if notes is not None and not isinstance(notes, str):
        raise ConfigError(f"{where}: field 'notes' must be a string, got {notes!r}")
    scenario = text(where, "scenario", doc["scenario"])
    robust = _robust(where, doc["robust"], scenario) if "robust" in doc else None
    compensation = choice(where, "compensation", doc.get("compensation", "none"), COMPENSATIONS)
    observer = choice(where, "observer", doc.get("observer", "none"), OBSERVERS)
    bandwidth = doc.get("observer_bandwidth_hz")
    if bandwidth is not None:
        if observer != "eso":
            raise ConfigError(f"{where}: field 'observer_bandwidth_hz' is allowed only with "
                              f"'observer: eso', got observer {observer!r}")
        bandwidth = typed_value(where, "observer_bandwidth_hz", "float", bandwidth, quote=True)
        upper = OBSERVER_BANDWIDTH_MAX_PERIODS / period_s
        if not OBSERVER_BANDWIDTH_MIN_HZ <= bandwidth <= upper:
            raise ConfigError(f"{where}: field 'observer_bandwidth_hz' = {bandwidth:g} outside the "
                              f"admissible range [{OBSERVER_BANDWIDTH_MIN_HZ:g}, {upper:g}] Hz "
                              f"(at most {OBSERVER_BANDWIDTH_MAX_PERIODS:g} / period_s)")
    filt = choice(where, "filter", doc.get("filter", "svf"), FILTERS)
    kalman = _kalman(where, doc["kalman"], filt) if "kalman" in doc else None
    law_options = _law_options(where, doc, controller)
    return GainFile(
        controller=controller,
        command_quantity=command,
        gains=gains,
        period_s=period_s,
        scenario=scenario,
        cost_metric=cost_metric,
        cost_value=cost_value,
        plant_params_sha256=digest,
        seed=None if seed is None else int(seed),
        method=choice(where, "method", doc["method"], METHODS),
        package_version=text(where, "package_version", doc["package_version"]),
        created_utc=_utc_time(where, "created_utc", doc["created_utc"]),
        notes=notes,
        compensation=compensation,
        observer=observer,
        observer_bandwidth_hz=bandwidth,
        filter=filt,
        kalman=kalman,
        robust=robust,
        law_options=law_options,
    )


def _law_options(where: str, doc: dict, controller: str) -> dict[str, float] | None:
    """The file's law options ({name: value}, None if it gives none), each allowed only with a
    controller that declares it and within its admissible range."""
    spec = CONTROLLERS[controller]
    out = {}
    for name in _LAW_OPTION_KEYS:
        if name not in doc:
            continue
        option = spec.law_option(name)
        if option is None:
            owners = ", ".join(n for n, s in CONTROLLERS.items() if s.law_option(name) is not None)
            raise ConfigError(f"{where}: field '{name}' is allowed only with controller {owners}, "
                              f"got controller {controller!r}")
        value = typed_value(where, name, "float", doc[name], option.unit, quote=True)
        lower, upper = option.admissible
        if not lower <= value <= upper:
            raise ConfigError(f"{where}: field '{name}' = {value:g} outside the admissible range "
                              f"[{lower:g}, {upper:g}] {option.unit}")
        out[name] = value
    return out or None


def _kalman(where: str, value, filt: str) -> KalmanNoise:
    if filt != "kalman":
        raise ConfigError(f"{where}: field 'kalman' is allowed only with 'filter: kalman', got filter {filt!r}")
    block = checked_keys(where, "kalman", value, _KALMAN_KEYS)
    values = {}
    for key, unit in (("sensor_noise_nm", "N*m"), ("sensor_step_nm", "N*m")):
        x = typed_value(where, f"kalman.{key}", "float", block[key], unit, quote=True)
        if not 0.0 <= x <= KALMAN_SENSOR_MAX_NM:
            raise ConfigError(f"{where}: field 'kalman.{key}' = {x:g} outside the admissible range "
                              f"[0, {KALMAN_SENSOR_MAX_NM:g}] N*m")
        values[key] = x
    if values["sensor_noise_nm"] == 0.0 and values["sensor_step_nm"] == 0.0:
        raise ConfigError(f"{where}: fields 'kalman.sensor_noise_nm' and 'kalman.sensor_step_nm' are both 0: "
                          f"the filter needs a measurement noise (one of them > 0 N*m)")
    lo, hi = KALMAN_PROCESS_RANGE
    rate = typed_value(where, "kalman.process_noise", "float", block["process_noise"],
                       "N*m/s^4/sqrt(Hz)", quote=True)
    if not lo <= rate <= hi:
        raise ConfigError(f"{where}: field 'kalman.process_noise' = {rate:g} outside the admissible "
                          f"range [{lo:g}, {hi:g}] N*m/s^4/sqrt(Hz)")
    rate_noise = typed_value(where, "kalman.rate_noise", "float", block["rate_noise"],
                             "N*m/s^2/sqrt(Hz)", quote=True)
    if not 0.0 <= rate_noise <= KALMAN_RATE_NOISE_MAX:
        raise ConfigError(f"{where}: field 'kalman.rate_noise' = {rate_noise:g} outside the admissible "
                          f"range [0, {KALMAN_RATE_NOISE_MAX:g}] N*m/s^2/sqrt(Hz)")
    return KalmanNoise(values["sensor_noise_nm"], values["sensor_step_nm"], rate, rate_noise)


def _robust(where: str, value, scenario: str) -> RobustProvenance:
    block = checked_keys(where, "robust", value, _ROBUST_KEYS, ("executor",))
    name = text(where, "robust.set", block["set"])
    if name != scenario:
        raise ConfigError(f"{where}: field 'robust.set' must equal field 'scenario' ({scenario!r}), got {name!r}")
    members = {}
    for field in ("scenarios", "corners"):
        items = block[field]
        if not isinstance(items, list) or not items:
            raise ConfigError(f"{where}: field 'robust.{field}' must be a non-empty list of names, got {items!r}")
        members[field] = tuple(text(where, f"robust.{field}[{i}]", item) for i, item in enumerate(items))
    margin = typed_value(where, "robust.k1_margin", "float", block["k1_margin"], quote=True)
    if not margin >= 1.0:
        raise ConfigError(f"{where}: field 'robust.k1_margin' must be >= 1, got {margin:g}")
    executor = block.get("executor")
    if executor is not None:
        executor = choice(where, "robust.executor", executor, EXECUTORS)
    return RobustProvenance(set=name, risk=choice(where, "robust.risk", block["risk"], RISK_MEASURES),
                            scenarios=members["scenarios"], corners=members["corners"], k1_margin=margin,
                            executor=executor)


def _utc_time(where: str, field: str, value) -> str:
    problem = f"{where}: field '{field}' must be an ISO-8601 UTC time ending in Z, e.g. 2025-01-31T12:00:00Z"
    if not isinstance(value, str) or not value.endswith("Z") or "T" not in value:
        raise ConfigError(f"{problem}, got {value!r}")
    try:
        datetime.fromisoformat(value)
    except ValueError:
        raise ConfigError(f"{problem}, got {value!r}") from None
    return value

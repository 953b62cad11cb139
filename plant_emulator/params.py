"""The plant parameter set: one YAML file, SI values, validated on load.

The numeric kernels take the parameters as a flat float64 vector (numba cannot take a
dataclass); `PlantParams.vector()` packs it in the order of the `P_*` indices below.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from elsd.schema import ConfigError, quantity, read_yaml, typed_value

SCHEMA = "els-params/1"

# The bench's protections, one definition each (the emulator's drive, the daemon's supervisor
# and the offline engine all read them from here, with the parameter file's ratings):
OVERSPEED_TRIP = 1.2    # the loading drive trips at 120 % of the rated motor speed
TORQUE_MARGIN = 1.5     # the daemon faults at |T| > T_rated x margin (limits.torque_margin default)
DEFAULT_PATH = resources.files("plant_emulator") / "data" / "els_params.yaml"

# What the loading drive takes as its command (docs/model.md, "Torque input"): the DBC drive an
# armature voltage U_d (V), a CiA 402 drive in cyclic synchronous torque mode a motor torque T_m
# (N*m at the motor shaft) that its own current loop follows.
ARMATURE_VOLTAGE = "armature_voltage"
MOTOR_TORQUE = "motor_torque"
COMMAND_QUANTITIES = (ARMATURE_VOLTAGE, MOTOR_TORQUE)
# the drive protocols (a bench config's drive.protocol, the CLIs' --drive) and what each takes
DRIVE_COMMANDS = {"dbc": ARMATURE_VOLTAGE, "cia402": MOTOR_TORQUE}
COMMAND_DRIVES = {ARMATURE_VOLTAGE: "the DBC drive", MOTOR_TORQUE: "a CiA 402 CST drive"}


# (group, name, unit, lower bound, upper bound): the unit is the one the model computes in (SI;
# "1": dimensionless), a file must write exactly it; bounds are physical plausibility, not tuning.
_SCHEMA: tuple[tuple[str, str, str, float, float], ...] = (
    ("loading_motor", "J_d", "kg*m^2", 1e-6, 10.0),
    ("loading_motor", "B_d", "N*m*s/rad", 0.0, 10.0),
    ("loading_motor", "K_d", "N*m/V", 1e-3, 1e3),
    ("loading_motor", "U_d_max", "V", 1.0, 1e3),
    ("loading_motor", "speed_max", "rad/s", 1.0, 1e5),
    ("loading_motor", "T_m_nominal", "N*m", 1e-3, 1e4),
    ("loading_motor", "thermal_tau_s", "s", 0.1, 1e5),
    ("reducer", "N", "1", 1.0, 1e3),
    ("torque_sensor", "K_s", "N*m/rad", 1.0, 1e7),
    ("torque_sensor", "T_rated", "N*m", 1.0, 1e5),
    ("actuator", "J_a", "kg*m^2", 1e-6, 100.0),
    ("actuator", "B_a", "N*m*s/rad", 0.0, 100.0),
    ("actuator", "K_a", "N*m/V", 1e-3, 1e3),
    ("actuator", "U_a_max", "V", 1.0, 1e3),
    ("actuator", "Kp", "V/rad", 0.0, 1e5),
    ("actuator", "Ki", "V/(rad*s)", 0.0, 1e6),
    ("actuator", "Kd", "V*s/rad", 0.0, 1e3),
    ("friction", "sigma0", "N*m/rad", 1e-3, 1e7),
    ("friction", "sigma1", "N*m*s/rad", 0.0, 1e4),
    ("friction", "sigma2", "N*m*s/rad", 0.0, 1e2),
    ("friction", "F_c", "N*m", 0.0, 1e3),
    ("friction", "F_s", "N*m", 0.0, 1e3),
    ("friction", "V_s", "rad/s", 1e-6, 1e3),
    ("disturbance", "rms", "N*m", 0.0, 1e3),
    ("disturbance", "f_low", "Hz", 0.0, 1e3),
    ("disturbance", "f_high", "Hz", 1e-3, 1e3),
    ("disturbance", "seed", "1", 0.0, 2**31),
    ("current_drive", "bandwidth", "Hz", 1.0, 1e5),
    ("current_drive", "T_m_peak_nm", "N*m", 1e-3, 1e4),
)
# a file field carried in PlantParams under another name
_FIELD_NAME = {"T_m_peak_nm": "T_m_max"}


@dataclass(frozen=True)
class PlantParams:
    J_d: float
    B_d: float
    K_d: float
    U_d_max: float
    speed_max: float
    T_m_nominal: float      # loading_motor.T_m_nominal: the motor's continuous (rated) torque
    thermal_tau_s: float    # loading_motor.thermal_tau_s: the I2t monitor's time constant (s)
    N: float
    K_s: float
    T_rated: float
    J_a: float
    B_a: float
    K_a: float
    U_a_max: float
    Kp: float
    Ki: float
    Kd: float
    sigma0: float
    sigma1: float
    sigma2: float
    F_c: float
    F_s: float
    V_s: float
    rms: float
    f_low: float
    f_high: float
    seed: float
    bandwidth: float        # current_drive.bandwidth: the torque drive's current loop, first order
    T_m_max: float          # current_drive.T_m_peak_nm: the motor's peak torque, both drives' limit
    # The torque drive's motor torque per unit of its target (its torque constant's error): not
    # in a parameter file, where it is 1 (a drive is set up for its motor); the plant corners
    # and the gain-margin scan move it as they move K_d for the voltage drive (elsd/sim/corners.py).
    torque_gain: float = 1.0
    digest: str = ""

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, name) for name in VECTOR_FIELDS], dtype=np.float64)

    @property
    def overspeed_rad_s(self) -> float:
        """|omega_m| beyond this latches the drive's FAULT_OVERSPEED (output 0, disabled)."""
        return OVERSPEED_TRIP * self.speed_max

    def torque_limit_nm(self, margin: float = TORQUE_MARGIN) -> float:
        """|T| beyond this is the daemon's OVERTORQUE fault (drive disabled)."""
        return margin * self.T_rated

    def loading_model(self, command: str = ARMATURE_VOLTAGE) -> tuple[float, float, float, float, float, float]:
        """K1..K6 of thesis eq. 3.21 (which the consistent derivation confirms, docs/model.md) for
        the drive's command quantity: only K1, the gain from the command to T'', depends on it
        (K_d U_d is the motor torque of the voltage drive; a torque drive is commanded T_m)."""
        K1 = self.K_s * self._drive_gain(command) / (self.N * self.J_d)
        K2 = self.B_d / self.J_d
        K3 = self.K_s / (self.N**2 * self.J_d)
        K4 = self.K_s
        K5 = self.K_s * self.B_d / self.J_d
        K6 = self.K_s / (self.N * self.J_d)
        return K1, K2, K3, K4, K5, K6

    def command_limit(self, command: str = ARMATURE_VOLTAGE) -> float:
        """The largest |command| the drive takes: the motor's peak torque T_m_max (N*m), the
        current limit of both drives; for the DBC drive as an armature voltage,
        min(U_d_max, T_m_max / K_d) (V): 17.5 V of the 150 V supply with the built-in file."""
        if check_command(command) == MOTOR_TORQUE:
            return self.T_m_max
        return min(self.U_d_max, self.T_m_max / self.K_d)

    def motor_torque_per_unit(self, command: str = ARMATURE_VOLTAGE) -> float:
        """The motor torque the protections take a command for: K_d (N*m/V) for the DBC drive,
        1 for a torque drive (its target is the torque; torque_gain is the plant's, not known
        to the daemon)."""
        return 1.0 if check_command(command) == MOTOR_TORQUE else self.K_d

    @property
    def thermal_limit_nm2(self) -> float:
        """The I2t monitor's threshold: T_m_nominal^2 (its state is a mean square torque)."""
        return self.T_m_nominal * self.T_m_nominal

    def thermal_decay(self, dt: float) -> float:
        """The I2t monitor's per-period weight a = 1 - exp(-dt / tau): the state s follows
        s += a (T_m^2 - s), a first-order lag of T_m^2 (docs/model.md section 15)."""
        return -math.expm1(-dt / self.thermal_tau_s)

    def command_lag_s(self, command: str = ARMATURE_VOLTAGE) -> float:
        """The time constant of the drive's response to its command: the torque drive's current
        loop, 1 / (2 pi f_bw); 0 for the voltage drive (no armature dynamics in the model)."""
        return 1.0 / (2.0 * math.pi * self.bandwidth) if check_command(command) == MOTOR_TORQUE else 0.0

    def _drive_gain(self, command: str) -> float:
        """Motor torque per unit of command: K_d (N*m/V) for the voltage drive, torque_gain (1)
        for the torque drive."""
        return getattr(self, DRIVE_GAIN_FIELD[check_command(command)])


# the field that is the drive's motor torque per unit of command, by command quantity
DRIVE_GAIN_FIELD = {ARMATURE_VOLTAGE: "K_d", MOTOR_TORQUE: "torque_gain"}


def check_command(command: str) -> str:
    """`command` if it is one of COMMAND_QUANTITIES; ValueError otherwise (a programming error:
    files and CLIs validate theirs with a ConfigError or a usage error first)."""
    if command not in COMMAND_QUANTITIES:
        raise ValueError(f"unknown command quantity {command!r} (one of {', '.join(COMMAND_QUANTITIES)})")
    return command


# a field added later goes to the vector's end: the compiled kernels' cached indices stay valid
_APPENDED = ("T_m_nominal", "thermal_tau_s")
VECTOR_FIELDS = tuple(f.name for f in fields(PlantParams) if f.name not in ("digest",) + _APPENDED) + _APPENDED
FILE_FIELDS = tuple(name for _, name, *_ in _SCHEMA)
FIELD_PATHS = {name: f"{group}.{name}" for group, name, *_ in _SCHEMA}    # "J_d": "loading_motor.J_d"
(P_J_D, P_B_D, P_K_D, P_U_D_MAX, P_SPEED_MAX, P_N, P_K_S, P_T_RATED, P_J_A, P_B_A, P_K_A,
 P_U_A_MAX, P_KP_A, P_KI_A, P_KD_A, P_SIGMA0, P_SIGMA1, P_SIGMA2, P_F_C, P_F_S, P_V_S,
 P_D_RMS, P_D_FLOW, P_D_FHIGH, P_D_SEED, P_BW_I, P_T_M_MAX, P_TORQUE_GAIN, P_T_M_NOMINAL,
 P_THERMAL_TAU) = range(len(VECTOR_FIELDS))


# Fields outside the digest: ratings that do not shape the plant's response (no plant kernel
# reads them); the envelope of the scenarios and the protections (the I2t monitor) do. A gain file's plant_params_sha256
# is of the plant it was tuned on, and that plant does not change with them.
UNDIGESTED_FIELDS = ("T_m_nominal", "thermal_tau_s")


# The fields a parameter file may give a `std` for (the 1-sigma uncertainty of an estimate,
# absolute, in the entry's unit; `elsd identify` writes it): the plant's physical quantities. Not
# the ratings (declared limits the protections use), the reducer ratio (a count of teeth), the
# actuator's position-loop gains (settings), nor the disturbance model of a load test.
UNCERTAIN_FIELDS = ("J_d", "B_d", "K_d", "K_s", "J_a", "B_a", "K_a", "sigma0", "sigma1", "sigma2",
                    "F_c", "F_s", "V_s", "bandwidth")


def load_params(path: str | Path | None = None) -> PlantParams:
    """Read and validate a parameter file; raise ConfigError naming file and field. A `std` is
    checked and not kept: the digest covers the values, the plant a controller's model is of
    (load_uncertainty reads the std)."""
    values, _ = _read(path)
    canonical = yaml.safe_dump({k: values[_FIELD_NAME.get(k, k)] for k in FILE_FIELDS
                                if k not in UNDIGESTED_FIELDS}, sort_keys=True)
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:16]
    return PlantParams(**values, digest=digest)


def load_uncertainty(path: str | Path | None = None) -> dict[str, float]:
    """{name: std} (PlantParams names) of the entries of a parameter file that give one; the
    file validated as load_params does. The built-in file (None) gives none."""
    return _read(path)[1]


def _read(path: str | Path | None) -> tuple[dict[str, float], dict[str, float]]:
    """(values, stds) of a parameter file, by PlantParams name."""
    where = str(path) if path is not None else "built-in els_params.yaml"
    doc = read_yaml(Path(path) if path is not None else DEFAULT_PATH, where, "parameter file")
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: top level must be a mapping")
    if doc.get("schema") != SCHEMA:
        raise ConfigError(f"{where}: field 'schema' must be '{SCHEMA}', got {doc.get('schema')!r}")
    groups = {g for g, *_ in _SCHEMA}
    for key in doc:
        if key != "schema" and key not in groups:
            raise ConfigError(f"{where}: unknown group '{key}' (allowed: {', '.join(sorted(groups))})")
    values: dict[str, float] = {}
    stds: dict[str, float] = {}
    for group in groups:
        block = doc.get(group)
        names = [n for g, n, *_ in _SCHEMA if g == group]
        if not isinstance(block, dict):
            raise ConfigError(f"{where}: group '{group}' is missing or not a mapping")
        for key in block:
            if key not in names:
                raise ConfigError(f"{where}: unknown field '{group}.{key}' (allowed: {', '.join(names)})")
    for group, name, unit, lo, hi in _SCHEMA:
        field = f"{group}.{name}"
        entry = doc[group].get(name)
        if entry is None:
            raise ConfigError(f"{where}: missing field '{field}'")
        value = quantity(where, field, entry, unit, extra_keys=("source", "std"))
        if not lo <= value <= hi:
            raise ConfigError(f"{where}: field '{field}.value' = {value} outside [{lo:g}, {hi:g}]")
        values[_FIELD_NAME.get(name, name)] = value
        if "std" in entry:
            stds[name] = _std(where, field, name, unit, entry["std"])
    if values["F_s"] < values["F_c"]:
        raise ConfigError(f"{where}: field 'friction.F_s' must be >= friction.F_c (static >= Coulomb)")
    if values["f_high"] <= values["f_low"]:
        raise ConfigError(f"{where}: field 'disturbance.f_high' must exceed disturbance.f_low")
    return values, stds


def _std(where: str, field: str, name: str, unit: str, std) -> float:
    if name not in UNCERTAIN_FIELDS:
        raise ConfigError(f"{where}: field '{field}.std': {name} is not a physical parameter an "
                          f"identification estimates (std is allowed on {', '.join(UNCERTAIN_FIELDS)})")
    std = typed_value(where, f"{field}.std", "float", std, unit, quote=True)
    if std < 0:
        raise ConfigError(f"{where}: field '{field}.std' = {std:g} must be >= 0 (the 1-sigma "
                          f"uncertainty, in {unit})")
    return std

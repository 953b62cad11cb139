"""The plant parameter set: one YAML file, SI values, validated on load.

The numeric kernels take the parameters as a flat float64 vector (numba cannot take a
dataclass); `PlantParams.vector()` packs it in the order of the `P_*` indices below.
"""
from __future__ import annotations

import hashlib
import math
import numbers
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

SCHEMA = "els-params/1"

# The bench's protections, one definition each (the emulator's drive, the daemon's supervisor
# and the offline engine all read them from here, with the parameter file's ratings):
OVERSPEED_TRIP = 1.2    # the loading drive trips at 120 % of the rated motor speed
TORQUE_MARGIN = 1.5     # the daemon faults at |T| > T_rated x margin (limits.torque_margin default)
DEFAULT_PATH = resources.files("plant_emulator") / "data" / "els_params.yaml"


class ConfigError(ValueError):
    """A configuration, parameter or gain file is wrong; the message names file and field."""


class StrictLoader(yaml.SafeLoader):
    """The one YAML loader for every file we read (parameter, gain, daemon and emulator
    configuration files): SafeLoader that refuses a duplicate key at any depth (a second
    `supervisor:` or `Kp:` would silently win, a second `reducer:` group replace the first) and
    keeps timestamps as the text written (created_utc is checked as a string either way)."""

    def construct_mapping(self, node, deep=False):
        first_line: dict = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node)
            if key in first_line:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key(s) {key} (first at line {first_line[key]})",
                    key_node.start_mark)
            first_line[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:timestamp"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


def read_yaml(file, where: str, what: str):
    """Read and parse a YAML file (a Path or an importlib resource) with StrictLoader; every
    failure is one ConfigError line naming the file: unreadable, not UTF-8, or the YAML error's
    position (a duplicate key: the line of its second occurrence, and the key)."""
    try:
        text = file.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read {what}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{where}: {what} is not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    try:
        return yaml.load(text, Loader=StrictLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = " ".join(str(exc.problem or exc.context or "syntax error").split())
        raise ConfigError(f"{where}: not valid YAML: {at}{problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: not valid YAML: {' '.join(str(exc).split())}") from None


_KIND_NAMES = {"bool": "true or false", "int": "a whole number", "float": "a number", "str": "a string"}


def typed_value(where: str, path: str, kind: str, value):
    """Check one configuration value against its kind ("bool", "int", "float", "str"; a
    trailing "?" allows null) and return it normalized (float/int); ConfigError otherwise.
    YAML's booleans are not numbers, and a float must be finite."""
    nullable = kind.endswith("?")
    kind = kind.rstrip("?")
    if value is None:
        if nullable:
            return None
        raise ConfigError(f"{where}: field {path}: must not be null")
    ok = {
        "bool": isinstance(value, bool),
        "int": isinstance(value, numbers.Integral) and not isinstance(value, bool),
        "float": isinstance(value, numbers.Real) and not isinstance(value, bool),
        "str": isinstance(value, str),
    }[kind]
    if not ok:
        raise ConfigError(f"{where}: field {path}: must be {_KIND_NAMES[kind]}"
                          f"{' or null' if nullable else ''}, got {value!r}")
    if kind == "float":
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: field {path}: must be finite, got {value}")
    elif kind == "int":
        value = int(value)
    return value


# (group, name, unit, lower bound, upper bound): the unit is the one the model computes in (SI;
# "1": dimensionless), a file must write exactly it; bounds are physical plausibility, not tuning.
_SCHEMA: tuple[tuple[str, str, str, float, float], ...] = (
    ("loading_motor", "J_d", "kg*m^2", 1e-6, 10.0),
    ("loading_motor", "B_d", "N*m*s/rad", 0.0, 10.0),
    ("loading_motor", "K_d", "N*m/V", 1e-3, 1e3),
    ("loading_motor", "U_d_max", "V", 1.0, 1e3),
    ("loading_motor", "speed_max", "rad/s", 1.0, 1e5),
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
)


@dataclass(frozen=True)
class PlantParams:
    J_d: float
    B_d: float
    K_d: float
    U_d_max: float
    speed_max: float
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

    def loading_model(self) -> tuple[float, float, float, float, float, float]:
        """K1..K6 of thesis eq. 3.21 (which the consistent derivation confirms, docs/model.md)."""
        K1 = self.K_s * self.K_d / (self.N * self.J_d)
        K2 = self.B_d / self.J_d
        K3 = self.K_s / (self.N**2 * self.J_d)
        K4 = self.K_s
        K5 = self.K_s * self.B_d / self.J_d
        K6 = self.K_s / (self.N * self.J_d)
        return K1, K2, K3, K4, K5, K6


VECTOR_FIELDS = tuple(f.name for f in fields(PlantParams) if f.name != "digest")
(P_J_D, P_B_D, P_K_D, P_U_D_MAX, P_SPEED_MAX, P_N, P_K_S, P_T_RATED, P_J_A, P_B_A, P_K_A,
 P_U_A_MAX, P_KP_A, P_KI_A, P_KD_A, P_SIGMA0, P_SIGMA1, P_SIGMA2, P_F_C, P_F_S, P_V_S,
 P_D_RMS, P_D_FLOW, P_D_FHIGH, P_D_SEED) = range(len(VECTOR_FIELDS))


def load_params(path: str | Path | None = None) -> PlantParams:
    """Read and validate a parameter file; raise ConfigError naming file and field."""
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
        if not isinstance(entry, dict) or "value" not in entry:
            raise ConfigError(f"{where}: field '{field}' must be a mapping with 'value', 'unit', 'source'")
        unknown = set(entry) - {"value", "unit", "source"}
        if unknown:
            raise ConfigError(f"{where}: field '{field}' has unknown key(s) {sorted(unknown)}")
        if entry.get("unit") != unit:
            raise ConfigError(f"{where}: field '{field}.unit' is {entry.get('unit')!r}, must be {unit!r}"
                              " (values are SI, in the unit the model computes in)")
        value = entry["value"]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: field '{field}.value' must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value) or not lo <= value <= hi:
            raise ConfigError(f"{where}: field '{field}.value' = {value} outside [{lo:g}, {hi:g}]")
        values[name] = value
    if values["F_s"] < values["F_c"]:
        raise ConfigError(f"{where}: field 'friction.F_s' must be >= friction.F_c (static >= Coulomb)")
    if values["f_high"] <= values["f_low"]:
        raise ConfigError(f"{where}: field 'disturbance.f_high' must exceed disturbance.f_low")
    canonical = yaml.safe_dump({k: values[k] for k in VECTOR_FIELDS}, sort_keys=True)
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:16]
    return PlantParams(**values, digest=digest)

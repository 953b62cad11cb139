"""The one schema engine (elsd/schema.py) under each of the four file kinds it reads: a daemon
configuration, an emulator configuration, a parameter file and a gain file. In each, a duplicate
key at any depth and a value in another unit are refused with one line naming the file, the
field and the reason."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from elsd.daemon.config import load_config as load_daemon_config
from elsd.gains import default_gain_path, load_gain_file
from elsd.schema import ConfigError, Field, between, checked_fields, quantity, typed_value
from plant_emulator.config import load_config as load_emulator_config
from plant_emulator.params import DEFAULT_PATH as PARAMS_PATH
from plant_emulator.params import load_params

LOADERS = {"daemon": load_daemon_config, "emulator": load_emulator_config,
           "params": load_params, "gains": load_gain_file}


def refusal(kind: str, path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        LOADERS[kind](path)
    message = str(info.value)
    assert "\n" not in message, message
    assert message.startswith(f"{path}: "), message
    return message


def gain_text(**changes) -> str:
    doc = yaml.safe_load(default_gain_path("pid_gwo").read_text())
    for dotted, value in changes.items():
        *parents, last = dotted.split("__")
        block = doc
        for key in parents:
            block = block[key]
        block[last] = value
    return yaml.safe_dump(doc, sort_keys=False)


def params_text(unit_of_j_d: str | None = None) -> str:
    text = PARAMS_PATH.read_text()
    return text if unit_of_j_d is None else text.replace("unit: kg*m^2,", f'unit: "{unit_of_j_d}",', 1)


# (file kind, text with a duplicate key, the duplicated key, the line of its second occurrence)
DUPLICATES = [
    ("daemon", "realtime:\n  priority: 50\n  priority: 10\n", "priority", 3),
    ("daemon", "bus:\n  channel: '@els'\nperiod_s: 0.001\nbus:\n  bitrate: 500000\n", "bus", 4),
    ("emulator", "actuator:\n  profile:\n    amplitude_rad: 0.5\n    amplitude_rad: 5.0\n", "amplitude_rad", 4),
    ("emulator", "torque_sensor:\n  noise_std_nm: 0.0\ntorque_sensor:\n  noise_seed: 3\n", "torque_sensor", 3),
    ("params", params_text() + "friction:\n  F_c: {value: 1.0, unit: \"N*m\", source: x}\n", "friction", None),
    ("params", params_text().replace('  N:', '  N:     {value: 20.0, unit: "1", source: x}\n  N:', 1), "N", None),
    ("gains", gain_text() + "period_s: 0.002\n", "period_s", None),
    ("gains", gain_text().replace("  Kp:\n", "  Kp:\n    unit: V/(N*m)\n", 1), "unit", None),
]


@pytest.mark.parametrize("kind, text, key, line", DUPLICATES,
                         ids=[f"{d[0]}-{d[2]}" for d in DUPLICATES])
def test_a_duplicate_key_is_refused_in_every_file_kind(tmp_path, kind, text, key, line):
    path = tmp_path / f"{kind}.yaml"
    path.write_text(text)
    if line is None:
        line = [i + 1 for i, l in enumerate(text.splitlines()) if l.lstrip().startswith(f"{key}:")][1]
    message = refusal(kind, path)
    assert f"line {line}," in message and f"duplicate key(s) {key} " in message, message


# (file kind, text with a value in another unit, words the message must contain)
WRONG_UNITS = [
    ("daemon", "period_s: 1 ms\n", ["field period_s", "(in s)", "'1 ms'"]),
    ("daemon", "supervisor:\n  ramp_down_s: 50ms\n", ["field supervisor.ramp_down_s", "(in s)"]),
    ("daemon", "period_ms: 1\n", ["field period_ms", "unknown key", "period_s"]),
    ("emulator", "drive:\n  watchdog_timeout_s: 20 ms\n", ["field drive.watchdog_timeout_s", "(in s)"]),
    ("emulator", "torque_sensor:\n  noise_std_nm: 0.1 N*m\n", ["field torque_sensor.noise_std_nm", "(in N.m)"]),
    ("emulator", "actuator:\n  profile:\n    frequency_rad_s: 6.28\n",
     ["field actuator.profile.frequency_rad_s", "unknown key", "frequency_hz"]),
    ("params", params_text("g*m^2"), ["'loading_motor.J_d.unit'", "'g*m^2'", "'kg*m^2'"]),
    ("params", params_text("kg*m2"), ["'loading_motor.J_d.unit'", "'kg*m2'", "'kg*m^2'"]),
    ("gains", gain_text(gains__Kp__unit="mV/(N*m)"), ["'gains.Kp.unit'", "'mV/(N*m)'", "'V/(N*m)'"]),
    ("gains", gain_text(gains__Kd__unit=None), ["'gains.Kd.unit'", "None", "'V*s/(N*m)'"]),
]


@pytest.mark.parametrize("kind, text, words", WRONG_UNITS, ids=[f"{w[0]}-{i}" for i, w in enumerate(WRONG_UNITS)])
def test_a_value_in_another_unit_is_refused_in_every_file_kind(tmp_path, kind, text, words):
    path = tmp_path / f"{kind}.yaml"
    path.write_text(text)
    message = refusal(kind, path)
    assert all(word in message for word in words), message


def test_the_shipped_files_of_every_kind_load():
    assert load_daemon_config().period_s == 1e-3
    assert load_emulator_config().mode in ("real-time", "lock-step")
    assert load_params().N == 35.0
    assert load_gain_file(default_gain_path("pid_gwo")).controller == "pid"


# --- the engine itself ---------------------------------------------------------------------------

FIELDS = (Field("period_s", "float", between(1e-4, 10.0, " s"), 1e-3),
          Field("drive.gap", "int", between(1, 15)),
          Field("drive.name", "str?"))


def test_checked_fields_flattens_and_checks_only_what_the_document_gives():
    assert checked_fields({"drive": {"gap": 3}}, "f.yaml", FIELDS) == {"drive.gap": 3}
    assert checked_fields({"period_s": 2e-3, "drive": {"name": None}}, "f.yaml", FIELDS) == {
        "period_s": 2e-3, "drive.name": None}


@pytest.mark.parametrize("doc, message", [
    ({"period_s": 1}, None),
    ({"period_s": 50}, "f.yaml: field period_s: must be in [0.0001, 10] s, got 50"),
    ({"period_s": "1 ms"}, "f.yaml: field period_s: must be a number (in s), got '1 ms'"),
    ({"period_s": True}, "f.yaml: field period_s: must be a number (in s), got True"),
    ({"drive": {"gap": 2.5}}, "f.yaml: field drive.gap: must be a whole number, got 2.5"),
    ({"drive": {"speed": 1}}, "f.yaml: field drive.speed: unknown key 'drive.speed' (allowed here: gap, name)"),
    ({"drive": 3}, "f.yaml: field drive: must be a mapping of gap, name, got 3"),
])
def test_checked_fields_refuses_with_one_line(doc, message):
    if message is None:
        assert checked_fields(doc, "f.yaml", FIELDS) == {"period_s": 1.0}
        return
    with pytest.raises(ConfigError) as info:
        checked_fields(doc, "f.yaml", FIELDS)
    assert str(info.value) == message


def test_a_quantity_is_its_value_in_exactly_the_fields_unit():
    assert quantity("p.yaml", "g.J", {"value": 2, "unit": "kg*m^2"}, "kg*m^2") == 2.0
    for entry, words in [({"value": 2, "unit": "g*m^2"}, "'g.J.unit' is 'g*m^2', must be 'kg*m^2'"),
                         ({"value": 2}, "'g.J.unit' is None"),
                         ({"unit": "kg*m^2"}, "missing key 'g.J.value'"),
                         ({"value": 2, "unit": "kg*m^2", "note": "x"}, "unknown key 'g.J.note'"),
                         ({"value": float("nan"), "unit": "kg*m^2"}, "'g.J.value' must be finite"),
                         (2.0, "'g.J' must be a mapping with value, unit")]:
        with pytest.raises(ConfigError, match="^p.yaml: ") as info:
            quantity("p.yaml", "g.J", entry, "kg*m^2")
        assert words in str(info.value)


def test_typed_value_names_the_unit_only_when_it_has_one():
    with pytest.raises(ConfigError, match=r"field n: must be a whole number, got 'x'$"):
        typed_value("f.yaml", "n", "int", "x")
    with pytest.raises(ConfigError, match=r"field t: must be a number \(in s\) or null, got 'x'$"):
        typed_value("f.yaml", "t", "float?", "x", "s")

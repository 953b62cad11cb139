"""Gain files: the format, the round trip, the atomic write and every refusal of the loader."""
from __future__ import annotations

import copy
import os
import stat
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from elsd import gains
from elsd.gains import CONTROLLER_GAINS, GainFile, default_gain_path, load_gain_file, write_gain_file
from elsd.control import DEFAULT_OBSERVER_BANDWIDTH_HZ, ControlOptions
from elsd.schema import ConfigError

# A Ziegler-Nichols PID: the thesis' Kp = 35.1 exceeds Table 4.4's 25 yet is admissible (Ki, Kd made up).
PID_DOCUMENT = {
    "schema": "els-gains/1",
    "controller": "pid",
    "command_quantity": "armature_voltage",
    "gains": {
        "Kp": {"value": 35.1, "unit": "V/(N*m)"},
        "Ki": {"value": 520.0, "unit": "V/(N*m*s)"},
        "Kd": {"value": 0.59, "unit": "V*s/(N*m)"},
    },
    "period_s": 0.001,
    "scenario": "sine_10nm_1hz",
    "cost": {"metric": "iae", "value": 0.125},
    "plant_params_sha256": "0123456789abcdef",
    "seed": None,
    "method": "zn",
    "package_version": "0.1.0",
    "created_utc": "2025-01-31T12:00:00Z",
}

PID_GAIN_FILE = GainFile(
    controller="pid",
    gains={"Kp": 35.1, "Ki": 520.0, "Kd": 0.59},
    period_s=0.001,
    scenario="sine_10nm_1hz",
    cost_metric="iae",
    cost_value=0.125,
    plant_params_sha256="0123456789abcdef",
    seed=None,
    method="zn",
    package_version="0.1.0",
    created_utc="2025-01-31T12:00:00Z",
    command_quantity="armature_voltage",
)

STSMC_GAIN_FILE = GainFile(
    controller="stsmc",
    gains={"q": 4.2, "Y1": 12.345678901234567, "Y2": 0.0001},
    period_s=0.0005,
    scenario="step_5nm",
    cost_metric="itae",
    cost_value=3.0e-7,
    plant_params_sha256="0123456789abcdef" * 4,
    seed=42,
    method="gwo",
    package_version="0.1.0",
    created_utc="2025-01-31T12:00:00.250000Z",
    command_quantity="armature_voltage",
    notes="30 wolves x 50 iterations\nsecond line",
)


def write_text(tmp_path, text, name="gains.yaml"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def write_document(tmp_path, doc):
    return write_text(tmp_path, yaml.safe_dump(doc, sort_keys=False))


def refusal(path, **kwargs) -> str:
    with pytest.raises(ConfigError) as caught:
        load_gain_file(path, **kwargs)
    message = str(caught.value)
    assert message.startswith(f"{path}: "), message
    return message


# --- format and round trip -------------------------------------------------------------------

def test_the_documented_layout_loads_as_the_gain_file(tmp_path):
    assert load_gain_file(write_document(tmp_path, PID_DOCUMENT)) == PID_GAIN_FILE


def test_the_writer_produces_the_documented_layout(tmp_path):
    path = tmp_path / "pid_zn.yaml"
    write_gain_file(path, PID_GAIN_FILE)
    assert yaml.safe_load(path.read_text()) == PID_DOCUMENT
    assert list(yaml.safe_load(path.read_text())) == list(PID_DOCUMENT)


@pytest.mark.parametrize("gain_file", [PID_GAIN_FILE, STSMC_GAIN_FILE], ids=["pid", "stsmc"])
def test_write_then_load_gives_an_equal_object(tmp_path, gain_file):
    path = tmp_path / "gains.yaml"
    write_gain_file(path, gain_file)
    assert load_gain_file(path, expect_controller=gain_file.controller) == gain_file


def test_a_file_without_the_switches_runs_the_thesis_law_and_a_written_one_keeps_them(tmp_path):
    loaded = load_gain_file(write_document(tmp_path, PID_DOCUMENT))
    assert (loaded.compensation, loaded.observer, loaded.observer_bandwidth_hz) == ("none", "none", None)
    assert loaded.options == ControlOptions()
    # the thesis-reproduction files name no switches; the shipped robust GWO files were tuned with them
    for name in gains.DEFAULT_GAIN_FILES:
        assert load_gain_file(default_gain_path(name, nominal=True)).options == ControlOptions()
    # the margin tunes take the torque rate by the backward difference, the PID its reference
    # feed-forward (issue 19)
    assert load_gain_file(default_gain_path("stsmc_gwo")).options == ControlOptions("motion", "eso", 50.0,
                                                                                   filter="none")
    assert load_gain_file(default_gain_path("pid_gwo")).options == ControlOptions(
        "motion", "eso", 50.0, filter="none", law_options=(("reference_feedforward", 1.0),))
    switched = replace(PID_GAIN_FILE, compensation="motion", observer="eso", observer_bandwidth_hz=80.0)
    path = tmp_path / "switched.yaml"
    write_gain_file(path, switched)
    assert load_gain_file(path) == switched
    assert load_gain_file(path).options == ControlOptions("motion", "eso", 80.0)
    doc = yaml.safe_load(path.read_text())
    assert (doc["compensation"], doc["observer"], doc["observer_bandwidth_hz"]) == ("motion", "eso", 80.0)
    # eso without a bandwidth: the default one; the range scales with the period
    no_bandwidth = load_gain_file(write_document(tmp_path, {**PID_DOCUMENT, "observer": "eso"}))
    assert no_bandwidth.options == ControlOptions("none", "eso", DEFAULT_OBSERVER_BANDWIDTH_HZ)
    slow = {**PID_DOCUMENT, "period_s": 0.005, "observer": "eso", "observer_bandwidth_hz": 41.0}
    assert "[0.1, 40] Hz" in refusal(write_document(tmp_path, slow))


def test_numpy_numbers_from_the_optimizer_are_written_as_plain_numbers(tmp_path):
    path = tmp_path / "gains.yaml"
    x = np.array([4.2, 12.5, 0.0001])
    write_gain_file(path, replace(STSMC_GAIN_FILE, gains=dict(zip(("q", "Y1", "Y2"), x)), seed=np.int64(42),
                                  cost_value=np.float64(0.5)))
    loaded = load_gain_file(path)
    assert loaded.gains == {"q": 4.2, "Y1": 12.5, "Y2": 0.0001} and loaded.seed == 42
    assert all(type(v) is float for v in loaded.gains.values()) and type(loaded.seed) is int


def test_an_unquoted_created_utc_stays_the_text_written(tmp_path):
    quoted = yaml.safe_dump(PID_DOCUMENT, sort_keys=False)
    text = quoted.replace("'2025-01-31T12:00:00Z'", "2025-01-31T12:00:00Z")
    assert "created_utc: 2025-01-31T12:00:00Z\n" in text
    assert load_gain_file(write_text(tmp_path, text)).created_utc == "2025-01-31T12:00:00Z"


def test_a_written_file_is_readable_by_the_daemon_user(tmp_path):
    path = tmp_path / "gains.yaml"
    write_gain_file(path, PID_GAIN_FILE)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


# --- the gain table ----------------------------------------------------------------------------

def test_thesis_bounds_are_those_of_thesis_table_4_4():
    table = {c: {s.name: (s.unit, s.thesis) for s in specs} for c, specs in CONTROLLER_GAINS.items()}
    assert table == {
        "stsmc": {"q": ("1/s", (1e-4, 10.0)), "Y1": ("V/(N*m/s)^0.5", (1e-4, 15.0)),
                  "Y2": ("V/s", (1e-4, 30.0))},
        "pid": {"Kp": ("V/(N*m)", (1e-4, 25.0)), "Ki": ("V/(N*m*s)", (1e-4, 15.0)),
                "Kd": ("V*s/(N*m)", (1e-4, 10.0))},
    }


def test_default_tuning_bounds_are_table_4_4_but_the_stsmc_q_up_to_1000():
    """The project's box (issue 9 §3): the shipped stsmc_gwo.yaml was tuned with q <= 1000 1/s."""
    for specs in CONTROLLER_GAINS.values():
        for spec in specs:
            assert spec.tuning == ((1e-4, 1000.0) if spec.name == "q" else spec.thesis), spec.name


ALL_GAINS = [spec for specs in CONTROLLER_GAINS.values() for spec in specs]


@pytest.mark.parametrize("spec", ALL_GAINS, ids=[spec.name for spec in ALL_GAINS])
def test_the_admissible_range_contains_the_tuning_bounds(spec):
    assert spec.admissible[0] <= spec.tuning[0] < spec.tuning[1] <= spec.admissible[1]
    assert spec.admissible[0] <= spec.thesis[0] < spec.thesis[1] <= spec.admissible[1]


@pytest.mark.parametrize("name", ["stsmc_gwo", "pid_gwo", "pid_zn"])
def test_default_gain_path_is_in_the_package_data(name):
    path = default_gain_path(name)
    assert path == Path(gains.__file__).parent / "data" / "gains" / f"{name}.yaml"
    nominal = default_gain_path(name, nominal=True)
    assert nominal == Path(gains.__file__).parent / "data" / "gains" / "nominal" / f"{name}.yaml"
    assert nominal.is_file()


def test_default_gain_path_refuses_an_unknown_name():
    with pytest.raises(ValueError, match="pid_zn"):
        default_gain_path("pid_best")


# --- atomic write ------------------------------------------------------------------------------

def fail(*args, **kwargs):
    raise OSError(28, "No space left on device")


@pytest.mark.parametrize(
    "target, name",
    [(gains.os, "replace"), (gains.os, "fsync"), (gains.yaml, "safe_dump")],
    ids=["os.replace", "os.fsync", "yaml.safe_dump"],
)
def test_a_failed_write_leaves_the_old_file_intact_and_no_temporary_file(tmp_path, monkeypatch, target, name):
    path = tmp_path / "gains.yaml"
    write_gain_file(path, STSMC_GAIN_FILE)
    old = path.read_bytes()
    monkeypatch.setattr(target, name, fail)
    with pytest.raises(OSError, match="No space"):
        write_gain_file(path, PID_GAIN_FILE)
    monkeypatch.undo()
    assert path.read_bytes() == old
    assert os.listdir(tmp_path) == ["gains.yaml"]


def test_the_writer_refuses_a_gain_file_the_loader_would_refuse(tmp_path):
    path = tmp_path / "gains.yaml"
    bad = replace(PID_GAIN_FILE, gains={"Kp": 2000.0, "Ki": 1.0, "Kd": 0.0})
    with pytest.raises(ConfigError, match=r"gains\.Kp\.value.*\[0, 1000\]"):
        write_gain_file(path, bad)
    assert os.listdir(tmp_path) == []


# --- refusals ----------------------------------------------------------------------------------

def test_refuses_a_missing_file(tmp_path):
    assert "cannot read" in refusal(tmp_path / "absent.yaml")


def test_refuses_a_directory(tmp_path):
    assert "cannot read" in refusal(tmp_path)


@pytest.mark.parametrize(
    "text, words",
    [
        ("gains: [unclosed\n", "not valid YAML"),
        (b"schema: \xff\xfe\n", "not UTF-8"),
        ("", "top level must be a mapping"),
        ("- pid\n- stsmc\n", "top level must be a mapping"),
        (yaml.safe_dump(PID_DOCUMENT, sort_keys=False).replace("  Kd:", "  Kp:"), "duplicate key(s) Kp"),
    ],
    ids=["not_yaml", "not_utf8", "empty", "a_list", "duplicate_key"],
)
def test_refuses_a_file_that_is_not_a_yaml_mapping(tmp_path, text, words):
    assert words in refusal(write_text(tmp_path, text))


def edit(dotted: str, value):
    def apply(doc):
        *parents, key = dotted.split(".")
        for parent in parents:
            doc = doc[parent]
        doc[key] = value
    return apply


def drop(dotted: str):
    def apply(doc):
        *parents, key = dotted.split(".")
        for parent in parents:
            doc = doc[parent]
        del doc[key]
    return apply


STSMC_DOCUMENT = {
    **PID_DOCUMENT,
    "controller": "stsmc",
    "gains": {"q": {"value": 4.2, "unit": "1/s"}, "Y1": {"value": 12.5, "unit": "V/(N*m/s)^0.5"},
              "Y2": {"value": 20.0, "unit": "V/s"}},
}

DIGEST = "plant_params_sha256"

# (id, change, words the message must contain: the field, and what is allowed)
PID_REFUSALS = [
    ("schema_other", edit("schema", "els-gains/2"), ["'schema'", "els-gains/1"]),
    ("schema_missing", drop("schema"), ["'schema'", "els-gains/1"]),
    ("unknown_key", edit("bounds", {"Kp": [0, 25]}), ["'bounds'", "allowed: schema"]),
    *[(f"missing_{key}", drop(key), [f"'{key}'"]) for key in PID_DOCUMENT if key != "schema"],
    ("controller_other", edit("controller", "lqr"), ["'controller'", "stsmc, pid"]),
    ("gains_not_mapping", edit("gains", [35.1, 520.0, 0.59]), ["'gains'", "mapping"]),
    ("gain_unknown", edit("gains.Kf", {"value": 1.0, "unit": "V"}), ["'gains.Kf'", "Kp, Ki, Kd"]),
    ("gain_missing", drop("gains.Kd"), ["'gains.Kd'"]),
    ("gain_not_mapping", edit("gains.Kp", 35.1), ["'gains.Kp'", "mapping"]),
    ("gain_unknown_key", edit("gains.Kp.source", "ZN"), ["'gains.Kp.source'", "value, unit"]),
    ("gain_value_missing", drop("gains.Ki.value"), ["'gains.Ki.value'"]),
    ("gain_unit_missing", drop("gains.Ki.unit"), ["'gains.Ki.unit'"]),
    ("gain_unit_wrong", edit("gains.Kd.unit", "V*s/(N*mm)"), ["'gains.Kd.unit'", "'V*s/(N*m)'"]),
    ("gain_value_string", edit("gains.Kp.value", "35.1"), ["'gains.Kp.value'", "number"]),
    ("gain_value_bool", edit("gains.Kp.value", True), ["'gains.Kp.value'", "number"]),
    ("gain_value_null", edit("gains.Kp.value", None), ["'gains.Kp.value'", "number"]),
    ("gain_above_admissible", edit("gains.Kp.value", 1000.5), ["'gains.Kp.value'", "[0, 1000]"]),
    ("gain_below_admissible", edit("gains.Kd.value", -0.1), ["'gains.Kd.value'", "[0, 100]"]),
    ("period_zero", edit("period_s", 0.0), ["'period_s'", "> 0"]),
    ("period_negative", edit("period_s", -0.001), ["'period_s'", "> 0"]),
    ("period_string", edit("period_s", "1 ms"), ["'period_s'", "number"]),
    ("period_bool", edit("period_s", True), ["'period_s'", "number"]),
    ("period_inf", edit("period_s", float("inf")), ["'period_s'", "finite"]),
    ("scenario_not_str", edit("scenario", 3), ["'scenario'", "string"]),
    ("scenario_empty", edit("scenario", ""), ["'scenario'", "non-empty string"]),
    ("cost_not_mapping", edit("cost", 0.125), ["'cost'", "mapping"]),
    ("cost_unknown_key", edit("cost.horizon_s", 2.0), ["'cost.horizon_s'", "metric, value"]),
    ("cost_metric_missing", drop("cost.metric"), ["'cost.metric'"]),
    ("cost_value_missing", drop("cost.value"), ["'cost.value'"]),
    ("cost_metric_other", edit("cost.metric", "mse"), ["'cost.metric'", "iae, ise, itae"]),
    ("cost_value_negative", edit("cost.value", -1.0), ["'cost.value'", ">= 0"]),
    ("cost_value_nan", edit("cost.value", float("nan")), ["'cost.value'", "finite"]),
    ("cost_value_bool", edit("cost.value", False), ["'cost.value'", "number"]),
    ("digest_short", edit(DIGEST, "0123456789abcde"), [f"'{DIGEST}'", "16 to 64"]),
    ("digest_long", edit(DIGEST, "0" * 65), [f"'{DIGEST}'", "16 to 64"]),
    ("digest_not_hex", edit(DIGEST, "0123456789abcdeg"), [f"'{DIGEST}'", "hex"]),
    ("digest_upper", edit(DIGEST, "0123456789ABCDEF"), [f"'{DIGEST}'", "lowercase"]),
    ("digest_int", edit(DIGEST, 1234567890123456789), [f"'{DIGEST}'", "hex"]),
    ("seed_negative", edit("seed", -1), ["'seed'", "integer >= 0 or null"]),
    ("seed_float", edit("seed", 1.5), ["'seed'", "integer >= 0 or null"]),
    ("seed_bool", edit("seed", True), ["'seed'", "integer >= 0 or null"]),
    ("seed_string", edit("seed", "7"), ["'seed'", "integer >= 0 or null"]),
    ("method_other", edit("method", "pso"), ["'method'", "gwo, zn, manual"]),
    ("package_version_float", edit("package_version", 0.1), ["'package_version'", "string"]),
    ("package_version_empty", edit("package_version", ""), ["'package_version'", "string"]),
    ("created_no_z", edit("created_utc", "2025-01-31T12:00:00"), ["'created_utc'", "ending in Z"]),
    ("created_offset", edit("created_utc", "2025-01-31T12:00:00+00:00"), ["'created_utc'", "Z"]),
    ("created_date_only", edit("created_utc", "2025-01-31Z"), ["'created_utc'", "ISO-8601"]),
    ("created_bad_month", edit("created_utc", "2025-13-01T00:00:00Z"), ["'created_utc'", "ISO-8601"]),
    ("created_words", edit("created_utc", "last Tuesday Z"), ["'created_utc'", "ISO-8601"]),
    ("created_number", edit("created_utc", 1738324800), ["'created_utc'", "ISO-8601"]),
    ("notes_not_str", edit("notes", 5), ["'notes'", "string"]),
    ("compensation_other", edit("compensation", "feedforward"), ["'compensation'", "none, motion"]),
    ("compensation_bool", edit("compensation", True), ["'compensation'", "none, motion"]),
    ("compensation_null", edit("compensation", None), ["'compensation'", "none, motion"]),
    ("observer_other", edit("observer", "dob"), ["'observer'", "none, eso"]),
    ("observer_bandwidth_without_eso", edit("observer_bandwidth_hz", 50.0),
     ["'observer_bandwidth_hz'", "only with 'observer: eso'"]),
]
WITH_ESO = {**PID_DOCUMENT, "observer": "eso"}
ESO_REFUSALS = [
    ("bandwidth_string", edit("observer_bandwidth_hz", "50 Hz"), ["'observer_bandwidth_hz'", "number"]),
    ("bandwidth_zero", edit("observer_bandwidth_hz", 0.0), ["'observer_bandwidth_hz'", "[0.1, 200] Hz"]),
    ("bandwidth_above", edit("observer_bandwidth_hz", 250.0), ["'observer_bandwidth_hz'", "[0.1, 200] Hz"]),
    ("bandwidth_nan", edit("observer_bandwidth_hz", float("nan")), ["'observer_bandwidth_hz'", "finite"]),
]
STSMC_REFUSALS = [
    ("gains_of_other_controller", edit("controller", "pid"), ["'gains.q'", "Kp, Ki, Kd"]),
    ("gain_unit_not_str", edit("gains.Y2.unit", 1), ["'gains.Y2.unit'", "'V/s'"]),
    ("gain_value_nan", edit("gains.Y2.value", float("nan")), ["'gains.Y2.value'", "finite"]),
    ("gain_value_inf", edit("gains.Y2.value", float("inf")), ["'gains.Y2.value'", "finite"]),
    ("gain_above_admissible", edit("gains.Y2.value", 300.5), ["'gains.Y2.value'", "[0.0001, 300]"]),
    ("gain_zero", edit("gains.q.value", 0.0), ["'gains.q.value'", "[0.0001, 1000]"]),
]


REFUSALS = [(name, PID_DOCUMENT, change, words) for name, change, words in PID_REFUSALS] + [
    (f"stsmc_{name}", STSMC_DOCUMENT, change, words) for name, change, words in STSMC_REFUSALS] + [
    (f"eso_{name}", WITH_ESO, change, words) for name, change, words in ESO_REFUSALS]


@pytest.mark.parametrize("document, change, words", [r[1:] for r in REFUSALS], ids=[r[0] for r in REFUSALS])
def test_refuses_a_wrong_field_naming_the_file_the_field_and_what_is_allowed(
        tmp_path, document, change, words):
    doc = copy.deepcopy(document)
    change(doc)
    message = refusal(write_document(tmp_path, doc))
    for word in words:
        assert word in message, message


def test_refuses_a_file_for_another_controller_than_expected(tmp_path):
    message = refusal(write_document(tmp_path, PID_DOCUMENT), expect_controller="stsmc")
    assert "'controller'" in message and "'stsmc'" in message and "'pid'" in message


def test_expect_controller_must_name_a_controller(tmp_path):
    with pytest.raises(ValueError, match="expect_controller"):
        load_gain_file(write_document(tmp_path, PID_DOCUMENT), expect_controller="PID")


# --- robust provenance (optional block: files without it load as before) ----------------------

ROBUST_DOCUMENT = {
    **STSMC_DOCUMENT,
    "scenario": "robust",
    "robust": {"set": "robust", "risk": "mean+2std", "scenarios": ["rated-sine-1hz", "rated-chirp"],
               "corners": ["nominal", "J_d-30%"], "k1_margin": 2.0},
}


def test_a_robust_block_loads_as_the_provenance_and_round_trips(tmp_path):
    loaded = load_gain_file(write_document(tmp_path, ROBUST_DOCUMENT))
    assert loaded.robust == gains.RobustProvenance(
        set="robust", risk="mean+2std", scenarios=("rated-sine-1hz", "rated-chirp"),
        corners=("nominal", "J_d-30%"), k1_margin=2.0)
    path = tmp_path / "again.yaml"
    write_gain_file(path, loaded)
    assert yaml.safe_load(path.read_text()) == ROBUST_DOCUMENT
    assert load_gain_file(path) == loaded


def test_a_file_without_the_robust_block_has_no_provenance(tmp_path):
    assert load_gain_file(write_document(tmp_path, PID_DOCUMENT)).robust is None
    assert "robust" not in yaml.safe_load(default_gain_path("pid_zn").read_text())


ROBUST_REFUSALS = [
    ("not_mapping", edit("robust", "robust"), ["'robust'", "mapping"]),
    ("unknown_key", edit("robust.agents", 20), ["'robust.agents'", "set, risk, scenarios, corners, k1_margin"]),
    *[(f"missing_{key}", drop(f"robust.{key}"), [f"'robust.{key}'"]) for key in ROBUST_DOCUMENT["robust"]],
    ("set_not_the_scenario", edit("robust.set", "rated"), ["'robust.set'", "'scenario'", "'robust'"]),
    ("risk_other", edit("robust.risk", "cvar"), ["'robust.risk'", "worst, mean+2std"]),
    ("scenarios_empty", edit("robust.scenarios", []), ["'robust.scenarios'", "non-empty list"]),
    ("scenarios_a_string", edit("robust.scenarios", "rated-chirp"), ["'robust.scenarios'", "list"]),
    ("corner_not_str", edit("robust.corners", ["nominal", 3]), ["'robust.corners[1]'", "string"]),
    ("margin_below_1", edit("robust.k1_margin", 0.5), ["'robust.k1_margin'", ">= 1"]),
    ("margin_bool", edit("robust.k1_margin", True), ["'robust.k1_margin'", "number"]),
]


@pytest.mark.parametrize("change, words", [r[1:] for r in ROBUST_REFUSALS], ids=[r[0] for r in ROBUST_REFUSALS])
def test_refuses_a_wrong_robust_block_naming_the_field(tmp_path, change, words):
    doc = copy.deepcopy(ROBUST_DOCUMENT)
    change(doc)
    message = refusal(write_document(tmp_path, doc))
    for word in words:
        assert word in message, message

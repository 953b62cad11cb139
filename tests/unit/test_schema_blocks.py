"""The schema engine's pieces for files checked block by block (gain and campaign files):
checked_keys, choice, text, typed_value's quoted field names, refusal and input_path. Each
refusal is one line naming the file, the field and the reason."""
from __future__ import annotations

from pathlib import Path

import pytest

from elsd.schema import ConfigError, checked_keys, choice, input_path, refusal, text, typed_value


def message(call, *args, **kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        call(*args, **kwargs)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_a_block_must_be_a_mapping_of_allowed_keys_with_every_required_one():
    block = {"metric": "iae", "value": 1.0}
    assert checked_keys("g.yaml", "cost", block, ("metric", "value")) is block
    assert checked_keys("g.yaml", "", {"a": 1}, ("a",), ("b",)) == {"a": 1}
    assert message(checked_keys, "g.yaml", "cost", 0.5, ("metric",)) == \
        "g.yaml: field 'cost' must be a mapping, got 0.5"
    assert message(checked_keys, "c.yaml", "plant", [], (), ("grid",), quote=False) == \
        "c.yaml: field plant: must be a mapping, got []"
    assert message(checked_keys, "g.yaml", "cost", {"metric": "iae", "horizon": 2}, ("metric",), ("value",)) == \
        "g.yaml: unknown key 'cost.horizon' (allowed: metric, value)"
    assert message(checked_keys, "g.yaml", "", {"colour": "red"}, ("schema",)) == \
        "g.yaml: unknown key 'colour' (allowed: schema)"
    assert message(checked_keys, "g.yaml", "cost", {}, ("metric", "value")) == "g.yaml: missing key 'cost.metric'"


def test_a_choice_is_one_of_its_names_and_a_bool_is_not_a_name():
    assert choice("g.yaml", "method", "zn", ("gwo", "zn")) == "zn"
    assert message(choice, "g.yaml", "method", "pso", ("gwo", "zn")) == \
        "g.yaml: field 'method' must be one of gwo, zn, got 'pso'"
    assert message(choice, "c.yaml", "x.distribution", True, ("uniform",), quote=False) == \
        "c.yaml: field x.distribution: must be one of uniform, got True"


def test_text_must_be_a_non_empty_string():
    assert text("g.yaml", "scenario", "step") == "step"
    for value in ("", 3, None):
        assert message(text, "g.yaml", "scenario", value) == \
            f"g.yaml: field 'scenario' must be a non-empty string, got {value!r}"


def test_typed_value_quotes_the_field_when_asked_and_names_a_missing_value_by_its_kind():
    assert typed_value("g.yaml", "period_s", "float", 1, quote=True) == 1.0
    assert message(typed_value, "g.yaml", "period_s", "float", "1 ms", quote=True) == \
        "g.yaml: field 'period_s' must be a number, got '1 ms'"
    assert message(typed_value, "g.yaml", "cost.value", "float", float("inf"), quote=True) == \
        "g.yaml: field 'cost.value' must be finite, got inf"
    assert message(typed_value, "f.yaml", "n", "int", None) == "f.yaml: field n: must be a whole number, got None"
    assert typed_value("f.yaml", "n", "int?", None) is None


def test_refusal_is_the_files_one_line_and_input_path_reads_from_the_files_folder(tmp_path):
    assert message(refusal("f.yaml"), "period_s", "must be > 0") == "f.yaml: field period_s: must be > 0"
    assert input_path(tmp_path, "p.yaml") == tmp_path / "p.yaml"
    assert input_path(tmp_path, "/etc/p.yaml") == Path("/etc/p.yaml")
    assert input_path(tmp_path, "~/p.yaml") == Path.home() / "p.yaml"

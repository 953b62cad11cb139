"""The daemon's configuration file: defaults, resolution of paths, and every refusal."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from elsd.control import DEFAULT_OBSERVER_BANDWIDTH_HZ, ControlOptions
from elsd.daemon.config import DEFAULT_PATH, control_options, load_config
from elsd.gains import default_gain_path
from elsd.schema import ConfigError


def write(tmp_path: Path, doc) -> Path:
    path = tmp_path / "elsd.yaml"
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return path


def test_shipped_file_loads_and_equals_the_built_in_defaults(tmp_path):
    shipped = load_config(DEFAULT_PATH)
    empty = load_config(write(tmp_path, "{}"))
    for field in ("bus", "period_s", "realtime", "controller", "gain_file_path", "limits",
                  "supervisor", "telemetry", "output_dir", "control_socket", "can_log"):
        assert getattr(shipped, field) == getattr(empty, field), field


def test_defaults_are_the_documented_ones():
    c = load_config()
    assert (c.bus.interface, c.bus.channel, c.period_s) == ("unix", "@els", 0.001)
    assert c.controller == "stsmc" and c.gain_file_path == default_gain_path("stsmc_gwo")
    assert c.limits.torque_max_nm == pytest.approx(1.5 * c.params.T_rated)
    assert c.limits.command_max_v == c.params.command_limit() == c.params.T_m_max / c.params.K_d   # 17.5 V
    assert c.supervisor.torque_timeout_periods == 3
    assert (c.realtime.answer_wait, c.realtime.time_scale) == ("block", 1.0)
    assert c.realtime.cpu_latency_us == 0
    assert c.telemetry.optional is False, "a lost telemetry makes the exit status say so"


def test_the_cpu_latency_request_can_be_left_out(tmp_path):
    assert load_config(write(tmp_path, {"realtime": {"cpu_latency_us": None}})).realtime.cpu_latency_us is None


@pytest.mark.parametrize("bus", [{"interface": "socketcan", "channel": "vcan0"},
                                 {"interface": "unix", "channel": "@bench"},
                                 {"interface": "virtual", "channel": "x"}])
def test_slow_motion_is_accepted_on_an_emulated_bus(tmp_path, bus):
    c = load_config(write(tmp_path, {"bus": bus, "realtime": {"time_scale": 5.0}}))
    assert c.realtime.time_scale == 5.0


def test_pid_defaults_to_the_shipped_gwo_pid_gains(tmp_path):
    c = load_config(write(tmp_path, {"controller": {"type": "pid"}}))
    assert c.gain_file_path == default_gain_path("pid_gwo") and c.gain_file.controller == "pid"


def test_the_switches_are_the_gain_files_unless_the_configuration_sets_them(tmp_path):
    gain_doc = yaml.safe_load(default_gain_path("pid_gwo").read_text())
    gain_doc.update(compensation="motion", observer="eso", observer_bandwidth_hz=30.0)
    (tmp_path / "g.yaml").write_text(yaml.safe_dump(gain_doc))
    base = {"controller": {"type": "pid", "gain_file": "g.yaml"}}
    # the shipped PID's filter (none) and reference feed-forward come with its file
    own = {"filter": "none", "law_options": (("reference_feedforward", 1.0),)}
    c = load_config(write(tmp_path, base))
    assert control_options(c, c.gain_file) == ControlOptions("motion", "eso", 30.0, **own)
    c = load_config(write(tmp_path, {"controller": {**base["controller"], "compensation": "none",
                                                    "observer_bandwidth_hz": 60.0}}))
    assert control_options(c, c.gain_file) == ControlOptions("none", "eso", 60.0, **own)
    c = load_config(write(tmp_path, {"controller": {"compensation": "motion", "observer": "eso"}}))
    # the filter is the default file's (stsmc_gwo.yaml: none), the configuration sets no filter
    assert control_options(c, c.gain_file) == ControlOptions("motion", "eso", DEFAULT_OBSERVER_BANDWIDTH_HZ,
                                                             filter="none")
    # no switch in the configuration: the shipped (robust) stsmc_gwo.yaml's own
    assert control_options(load_config(), load_config().gain_file) == ControlOptions("motion", "eso", 50.0,
                                                                                     filter="none")


def test_5_khz_is_allowed(tmp_path):
    c = load_config(write(tmp_path, {"period_s": 0.0002, "realtime": {"spin_s": 0.00005}}))
    assert c.period_s == 0.0002


def test_gain_file_is_relative_to_the_configuration_file(tmp_path):
    (tmp_path / "gains").mkdir()
    (tmp_path / "gains" / "mine.yaml").write_text(default_gain_path("pid_zn").read_text())
    c = load_config(write(tmp_path, {"controller": {"type": "pid", "gain_file": "gains/mine.yaml"}}))
    assert c.gain_file_path == tmp_path / "gains" / "mine.yaml" and c.gain_file.method == "zn"


@pytest.mark.parametrize("doc, field", [
    ({"bogus": 1}, "'bogus'"),
    ({"bus": {"speed": 1}}, "'bus.speed'"),
    ({"bus": "can0"}, "field bus:"),
    ({"bus": {"interface": "socketcann"}}, "field bus.interface"),
    ({"bus": {"channel": ""}}, "field bus.channel"),
    ({"bus": {"bitrate": "1M"}}, "field bus.bitrate"),
    ({"period_s": 0.0001}, "field period_s"),
    ({"period_s": 0.01}, "field period_s"),
    ({"period_s": True}, "field period_s"),
    ({"period_s": ".nan"}, "field period_s"),
    ({"period_s": None}, "field period_s"),
    ({"realtime": {"priority": 100}}, "field realtime.priority"),
    ({"realtime": {"priority": 1.5}}, "field realtime.priority"),
    ({"realtime": {"cpu": -1}}, "field realtime.cpu"),
    ({"realtime": {"lock_memory": 1}}, "field realtime.lock_memory"),
    ({"realtime": {"spin_s": 0.001}}, "field realtime.spin_s"),
    ({"realtime": {"answer_wait_fraction": 1.0}}, "field realtime.answer_wait_fraction"),
    ({"realtime": {"answer_wait": "busy"}}, "field realtime.answer_wait"),
    ({"realtime": {"time_scale": 0.5}}, "field realtime.time_scale"),
    ({"realtime": {"cpu_latency_us": -1}}, "field realtime.cpu_latency_us"),
    ({"realtime": {"cpu_latency_us": 1.5}}, "field realtime.cpu_latency_us"),
    ({"bus": {"interface": "socketcan", "channel": "can0"}, "realtime": {"time_scale": 5.0}},
     "field realtime.time_scale: slow motion (5) is for emulated benches only"),
    ({"controller": {"type": "lqr"}}, "field controller.type"),
    ({"controller": {"gain_file": "missing.yaml"}}, "field controller.gain_file"),
    ({"controller": {"type": "pid", "gain_file": str(default_gain_path("stsmc_gwo"))}},
     "field controller.gain_file"),
    ({"plant_params": "missing.yaml"}, "field plant_params"),
    ({"controller": {"compensation": "feedforward"}}, "field controller.compensation: must be one of none, motion"),
    ({"controller": {"compensation": True}}, "field controller.compensation"),
    ({"controller": {"observer": "dob"}}, "field controller.observer: must be one of none, eso"),
    ({"controller": {"observer_bandwidth_hz": 0.0}}, "field controller.observer_bandwidth_hz: must be in [0.1, 200] Hz"),
    ({"controller": {"observer_bandwidth_hz": "fast"}}, "field controller.observer_bandwidth_hz"),
    ({"limits": {"torque_margin": 0.5}}, "field limits.torque_margin"),
    ({"supervisor": {"torque_timeout_periods": 0}}, "field supervisor.torque_timeout_periods"),
    ({"supervisor": {"ramp_down_s": -1}}, "field supervisor.ramp_down_s"),
    ({"telemetry": {"rrd": "yes"}}, "field telemetry.rrd"),
    ({"telemetry": {"rrd": False, "spawn": True}}, "field telemetry.rrd"),
    ({"telemetry": {"spawn": True, "connect": "rerun+http://127.0.0.1:9876/proxy"}},
     "field telemetry.connect"),
    ({"telemetry": {"optional": "yes"}}, "field telemetry.optional"),
    ({"telemetry": {"optional": 1}}, "field telemetry.optional"),
    ({"telemetry": {"rrd": False, "optional": True}}, "field telemetry.optional"),
    ({"output_dir": 5}, "field output_dir"),
    ({"control_socket": "/tmp/" + "x" * 120}, "field control_socket"),
    ({"can_log": None}, "field can_log"),
    ({"schema": "elsd-config/0"}, "field schema"),
    ("[1, 2]", "top level"),
    ("bus: [", "not valid YAML"),
])
def test_bad_configuration_is_refused_naming_file_and_field(tmp_path, doc, field):
    if doc == {"period_s": ".nan"}:
        doc = "period_s: .nan"
    path = write(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(str(path)) and field in str(info.value)


def test_missing_configuration_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def run_elsd(*args, cwd):
    return subprocess.run([sys.executable, "-m", "elsd.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_elsd_run_with_a_bad_configuration_exits_2_and_starts_nothing(tmp_path):
    path = write(tmp_path, {"period_s": 1})
    result = run_elsd("run", "--config", str(path), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "field period_s" in result.stderr
    assert not (tmp_path / "out").exists()


def test_elsd_run_with_an_unknown_profile_exits_2(tmp_path):
    result = run_elsd("run", "--profile", "no-such-profile", "--out", str(tmp_path / "out"),
                      cwd=tmp_path)
    assert result.returncode == 2 and "no-such-profile" in result.stderr
    assert not (tmp_path / "out").exists()


def test_elsd_run_refuses_to_overwrite_an_earlier_run(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    result = run_elsd("run", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 2 and "summary.json" in result.stderr
    assert (out / "summary.json").read_text() == "{}"

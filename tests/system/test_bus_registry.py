"""Bus interfaces resolve through python-can's interface registry and entry points only.

The unix hub is reached as the `unix` entry point of pyproject.toml, like any installed
python-can interface; a name python-can does not know is refused in one line listing the valid
ones, by open_bus and by both processes' configurations.
"""
from __future__ import annotations

import subprocess
import sys
import time

import can
import can.interfaces
import pytest
import yaml

from elsd.bus import INTERFACES, TRANSPORTS, interface_problem, open_bus
from elsd.bus.unixbus import UnixSocketBus
from elsd.daemon.config import load_config as load_daemon_config
from plant_emulator.config import load_config as load_emulator_config
from elsd.schema import ConfigError

TYPO = "socketcann"


def test_the_valid_names_are_python_cans_registry_with_our_entry_point():
    assert set(INTERFACES) == set(can.interfaces.VALID_INTERFACES) & TRANSPORTS
    for name in set(can.interfaces.VALID_INTERFACES) - TRANSPORTS:     # the IP-network ones
        assert interface_problem(name).startswith(f"{name!r} is refused: ")
    assert "socketcand" not in INTERFACES
    assert {"socketcan", "unix", "virtual", "remote"} <= set(INTERFACES)
    assert can.interfaces.BACKENDS["unix"] == ("elsd.bus.unixbus", "UnixSocketBus")


def test_a_typo_gets_one_line_listing_every_valid_name():
    problem = interface_problem(TYPO)
    assert problem == f"must be one of {', '.join(INTERFACES)}, got '{TYPO}'" and "\n" not in problem
    assert interface_problem("unix") is None and interface_problem(None) is not None


def test_unix_opens_through_can_bus_and_takes_a_bitrate_as_the_others_do(tmp_path):
    path = str(tmp_path / "hub.sock")
    hub = subprocess.Popen([sys.executable, "-m", "elsd.bus.hub", "--path", path])
    try:
        for _ in range(200):
            try:
                a = open_bus({"interface": "unix", "channel": path, "bitrate": 1_000_000})
                break
            except can.CanInitializationError:
                time.sleep(0.05)
        else:
            pytest.fail("hub did not start")
        with a, can.Bus(interface="unix", channel=path) as b:
            assert isinstance(a, UnixSocketBus) and isinstance(b, UnixSocketBus)
            a.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b"\x01"))
            assert b.recv(timeout=2).arbitration_id == 0x55
    finally:
        hub.terminate()
        hub.wait(timeout=10)


@pytest.mark.parametrize("name", ["socketcan", "virtual", "kvaser", "pcan", "slcan"])
def test_both_configurations_take_any_python_can_interface(tmp_path, name):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"bus": {"interface": name, "channel": "can0"}}))
    assert load_daemon_config(path).bus.interface == name
    assert load_emulator_config(path).bus["interface"] == name


def test_both_configurations_refuse_a_typo_naming_file_and_field(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"bus": {"interface": TYPO, "channel": "can0"}}))
    for load in (load_daemon_config, load_emulator_config):
        with pytest.raises(ConfigError) as err:
            load(path)
        assert str(err.value) == f"{path}: field bus.interface: {interface_problem(TYPO)}"


def test_an_interface_that_cannot_open_here_says_why_in_one_line(tmp_path):
    # python-can's virtual bus accepts any channel; a remote server that is not there does not
    # answer: the emulator reports python-can's reason and exits 1 without starting
    done = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "--bus-interface", "remote",
                           "--bus-channel", "ws://127.0.0.1:9/", "--duration", "0.01"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith("plant-emulator: cannot open the CAN bus {'interface': 'remote'")


def test_the_emulator_cli_refuses_a_typo_listing_the_valid_names():
    done = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "--bus-interface", TYPO],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert f"invalid choice: '{TYPO}'" in last and all(f"'{n}'" in last for n in INTERFACES)

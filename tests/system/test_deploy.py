"""The bench deployment (deploy/): the safety properties of the systemd units, the CAN bring-up,
the installer, and the example configurations against the daemon's and the emulator's loaders.

The units are read with a small parser that keeps repeated keys (systemd allows them, and
configparser would keep only the last). `systemd-analyze verify` runs where the binary exists;
scripts run against a stand-in `ip` or `chroot` on PATH, so nothing here touches the machine's
network or users.
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import stat
import subprocess
import textwrap
from pathlib import Path

import pytest

from elsd.schema import ConfigError

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNITS = DEPLOY / "systemd"
NETWORKD = DEPLOY / "systemd-networkd"
SCRIPTS = ("can-up.sh", "vcan-up.sh", "install.sh")
BENCH_CONFIG = DEPLOY / "bench-can0.yaml"
EMULATOR_CONFIG = DEPLOY / "emulator-vcan0.yaml"


def read_unit(path: Path) -> dict[str, list[tuple[str, str]]]:
    """{section: [(key, value), ...]} in file order; an empty value (a reset) is kept."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current = None
    for number, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], [])
            continue
        assert current is not None and "=" in line, f"{path}:{number}: not 'Key=value' in a section"
        key, value = line.split("=", 1)
        current.append((key.strip(), value.strip()))
    return sections


def values(unit: dict, section: str, key: str) -> list[str]:
    """Every value of a key, list-valued settings split on whitespace."""
    return [word for k, v in unit.get(section, []) if k == key for word in v.split()]


def value(unit: dict, section: str, key: str) -> str | None:
    found = [v for k, v in unit.get(section, []) if k == key]
    assert len(found) <= 1, f"{key}= given {len(found)} times"
    return found[0] if found else None


@pytest.fixture(scope="module")
def elsd_unit():
    return read_unit(UNITS / "elsd.service")


@pytest.fixture(scope="module")
def emulator_unit():
    return read_unit(UNITS / "plant-emulator.service")


@pytest.fixture(scope="module")
def bench_config():
    from elsd.daemon.config import load_config
    return load_config(BENCH_CONFIG)


# --- elsd.service ---------------------------------------------------------------------------

def test_daemon_unit_runs_elsd_run_with_only_a_config_file(elsd_unit):
    # Nothing else on the command line: no option can start a test at boot or on a restart.
    argv = shlex.split(value(elsd_unit, "Service", "ExecStart"))
    assert argv == ["/opt/elsd/bin/elsd", "run", "--config", "/etc/elsd/elsd.yaml"]


def test_the_daemons_run_command_takes_a_config_file_and_would_autostart_only_when_told():
    # The unit's command line against the real parser: --config exists, and the one option
    # that starts a test without an operator (--autostart) is a flag the unit does not give.
    from elsd.cli import build_parser
    args = build_parser().parse_args(["run", "--config", "/etc/elsd/elsd.yaml"])
    assert args.config == Path("/etc/elsd/elsd.yaml")
    assert args.autostart is False


def test_daemon_unit_has_one_start_command_and_no_start_hooks(elsd_unit):
    service = dict.fromkeys(k for k, _ in elsd_unit["Service"])
    for hook in ("ExecStartPre", "ExecStartPost", "ExecCondition"):
        assert hook not in service
    assert len(values(elsd_unit, "Service", "ExecStart")) == 4


def test_daemon_is_restarted_only_after_a_failure_and_gives_up_on_a_crash_loop(elsd_unit):
    assert value(elsd_unit, "Service", "Restart") == "on-failure"
    # A configuration error (exit 2) fails every start alike: not retried.
    assert value(elsd_unit, "Service", "RestartPreventExitStatus") == "2"
    assert int(value(elsd_unit, "Unit", "StartLimitBurst")) <= 5
    assert value(elsd_unit, "Unit", "StartLimitIntervalSec") is not None


def test_daemon_stops_on_sigterm_with_time_to_ramp_down(elsd_unit, bench_config):
    assert value(elsd_unit, "Service", "KillSignal") == "SIGTERM"
    # Only the daemon gets it; it closes its telemetry child itself (which finalizes the .rrd).
    assert value(elsd_unit, "Service", "KillMode") == "mixed"
    timeout = value(elsd_unit, "Service", "TimeoutStopSec")
    assert re.fullmatch(r"\d+s", timeout) and int(timeout[:-1]) >= 5
    assert int(timeout[:-1]) > 10 * bench_config.supervisor.ramp_down_s


def test_daemon_reloads_gains_on_sighup(elsd_unit):
    assert value(elsd_unit, "Service", "ExecReload") == "/bin/kill -HUP $MAINPID"


def test_daemon_runs_as_its_own_unprivileged_user(elsd_unit):
    assert value(elsd_unit, "Service", "User") == "elsd"
    assert value(elsd_unit, "Service", "Group") == "elsd"
    assert value(elsd_unit, "Service", "NoNewPrivileges") == "yes"
    assert value(elsd_unit, "Service", "CapabilityBoundingSet") == ""
    assert value(elsd_unit, "Service", "AmbientCapabilities") is None


def test_daemon_may_take_its_configured_fifo_priority_and_lock_its_memory(elsd_unit, bench_config):
    # The daemon sets SCHED_FIFO on its loop thread itself, within these rlimits.
    assert value(elsd_unit, "Service", "LimitMEMLOCK") == "infinity"
    assert bench_config.realtime.lock_memory
    assert int(value(elsd_unit, "Service", "LimitRTPRIO")) >= bench_config.realtime.priority


def test_daemon_unit_leaves_scheduling_to_the_daemon_and_does_not_forbid_it(elsd_unit):
    service = dict(elsd_unit["Service"])
    assert "CPUSchedulingPolicy" not in service and "CPUSchedulingPriority" not in service
    assert service.get("RestrictRealtime", "no") == "no"
    # numba's LLVM JIT writes the code it then executes.
    assert service.get("MemoryDenyWriteExecute", "no") == "no"
    assert "PrivateNetwork" not in service


def test_daemon_starts_after_can0_exists_and_is_configured_and_stops_without_it(elsd_unit, bench_config):
    device = "sys-subsystem-net-devices-can0.device"
    assert device in values(elsd_unit, "Unit", "BindsTo")
    assert device in values(elsd_unit, "Unit", "After")
    assert "systemd-networkd-wait-online@can0.service" in values(elsd_unit, "Unit", "After")
    assert (bench_config.bus.interface, bench_config.bus.channel) == ("socketcan", "can0")


def test_daemon_may_open_can_and_unix_sockets_only(elsd_unit):
    families = values(elsd_unit, "Service", "RestrictAddressFamilies")
    assert set(families) == {"AF_UNIX", "AF_CAN", "AF_NETLINK"}


def test_control_socket_is_in_a_runtime_folder_only_group_elsd_can_enter(elsd_unit, bench_config):
    assert value(elsd_unit, "Service", "RuntimeDirectory") == "elsd"
    assert value(elsd_unit, "Service", "RuntimeDirectoryMode") == "0750"
    # Files the daemon creates keep group rights and give none to others.
    assert value(elsd_unit, "Service", "UMask") == "0007"
    assert bench_config.control_socket == Path("/run/elsd/elsd.sock")


def test_run_outputs_go_to_the_state_folder_the_unit_keeps_writable(elsd_unit, bench_config):
    assert value(elsd_unit, "Service", "ProtectSystem") == "strict"
    assert value(elsd_unit, "Service", "StateDirectory") == "elsd"
    assert bench_config.output_dir.is_relative_to("/var/lib/elsd")


def test_daemon_unit_hardening_is_on(elsd_unit):
    service = dict(elsd_unit["Service"])
    for key in ("ProtectHome", "PrivateTmp", "PrivateDevices", "ProtectKernelTunables",
                "ProtectKernelModules", "ProtectControlGroups", "RestrictSUIDSGID"):
        assert service.get(key) == "yes", key
    # A call outside the filter fails with EPERM rather than killing the daemon mid-test.
    assert service.get("SystemCallFilter") == "@system-service"
    assert service.get("SystemCallErrorNumber") == "EPERM"


# --- plant-emulator.service and networkd ------------------------------------------------------

def test_emulator_unit_runs_on_vcan0_before_the_daemon(emulator_unit):
    argv = shlex.split(value(emulator_unit, "Service", "ExecStart"))
    assert argv == ["/opt/elsd/bin/plant-emulator", "--config", "/etc/elsd/emulator.yaml"]
    assert "sys-subsystem-net-devices-vcan0.device" in values(emulator_unit, "Unit", "BindsTo")
    assert "elsd.service" in values(emulator_unit, "Unit", "Before")
    assert value(emulator_unit, "Service", "User") == "elsd"


def test_can0_network_matches_the_bench_bit_rate_and_restarts_after_bus_off(bench_config):
    network = read_unit(NETWORKD / "80-can0.network")
    assert value(network, "Match", "Name") == "can0"
    assert int(value(network, "CAN", "BitRate")) == bench_config.bus.bitrate == 1_000_000
    assert value(network, "CAN", "RestartSec") == "100ms"
    assert value(network, "Link", "RequiredForOnline") == "carrier"


def test_can_up_script_restarts_after_bus_off_as_networkd_does():
    script = (DEPLOY / "can-up.sh").read_text()
    assert re.search(r"^RESTART_MS=100\b", script, re.M)


def test_vcan0_netdev_creates_a_vcan_that_the_network_file_brings_up():
    netdev = read_unit(NETWORKD / "80-vcan0.netdev")
    assert (value(netdev, "NetDev", "Name"), value(netdev, "NetDev", "Kind")) == ("vcan0", "vcan")
    network = read_unit(NETWORKD / "80-vcan0.network")
    assert value(network, "Match", "Name") == "vcan0"


NETWORKD_BINARY = Path("/lib/systemd/systemd-networkd")


@pytest.mark.skipif(not NETWORKD_BINARY.exists(), reason=f"{NETWORKD_BINARY} not installed")
@pytest.mark.parametrize("name", ["80-can0.network", "80-vcan0.netdev", "80-vcan0.network"])
def test_networkd_knows_every_setting(name):
    # networkd's parser tables hold each "Section.Key" it accepts as a plain string.
    known = NETWORKD_BINARY.read_bytes()
    unit = read_unit(NETWORKD / name)
    for section, pairs in unit.items():
        for key, _ in pairs:
            assert f"{section}.{key}".encode() in known, f"{name}: [{section}] {key}="


def test_realtime_limits_allow_the_daemons_priority_and_unlimited_memlock(bench_config):
    lines = [line.split() for line in (DEPLOY / "limits.d" / "99-elsd-realtime.conf").read_text().splitlines()
             if line.strip() and not line.lstrip().startswith("#")]
    assert ["@realtime", "-", "rtprio", "95"] in lines
    assert ["@realtime", "-", "memlock", "unlimited"] in lines
    assert bench_config.realtime.priority <= 95


# --- example configurations -----------------------------------------------------------------

def test_bench_config_loads_with_the_daemons_loader(bench_config):
    assert bench_config.controller == "stsmc"
    assert bench_config.gain_file_path.name == "stsmc_gwo.yaml"
    assert bench_config.period_s == 0.001


def test_bench_config_sets_every_field_of_the_daemons_schema():
    # So the example shows the bench's values, not whatever the defaults become.
    import yaml
    from elsd.daemon.config import _FIELDS

    doc = yaml.safe_load(BENCH_CONFIG.read_text())
    for path, *_ in _FIELDS:
        node = doc
        for part in path.split("."):
            assert isinstance(node, dict) and part in node, f"{BENCH_CONFIG.name}: {path} not set"
            node = node[part]


def test_emulator_config_loads_with_the_emulators_loader():
    from plant_emulator.config import load_config
    config = load_config(EMULATOR_CONFIG)
    assert config.bus == {"interface": "socketcan", "channel": "vcan0"}
    assert config.mode == "real-time"


def test_the_loaders_refuse_a_misspelt_field(tmp_path):
    # The examples are checked by the strict loaders, not by these tests' reading of them.
    from elsd.daemon.config import load_config
    broken = tmp_path / "elsd.yaml"
    broken.write_text(BENCH_CONFIG.read_text().replace("lock_memory:", "lock_memmory:"))
    with pytest.raises(ConfigError, match="lock_memmory"):
        load_config(broken)


# --- scripts --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SCRIPTS)
def test_script_parses_and_stops_on_the_first_error(name):
    path = DEPLOY / name
    subprocess.run(["bash", "-n", str(path)], check=True)
    assert os.access(path, os.X_OK)
    expected = "set -euo pipefail" if name == "install.sh" else "set -eu"
    assert re.search(rf"^{re.escape(expected)}$", path.read_text(), re.M)


def fake_ip(tmp_path: Path, details: str | None) -> tuple[dict, Path]:
    """An `ip` on PATH that answers `ip -details link show` with `details` (None: no such
    interface) and logs every other call to calls.log."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "calls.log"
    (tmp_path / "details").write_text(details or "")
    script = bin_dir / "ip"
    script.write_text(textwrap.dedent(f"""\
        #!/bin/sh
        if [ "$1" = -details ]; then
            [ -s {tmp_path}/details ] || {{ echo 'Device does not exist.' >&2; exit 1; }}
            cat {tmp_path}/details
            exit 0
        fi
        echo "$*" >> {log}
        """))
    script.chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}:/usr/bin:/bin")
    return env, log


def calls(log: Path) -> list[str]:
    return log.read_text().splitlines() if log.exists() else []


CAN0_UP = """\
3: can0: <NOARP,UP,LOWER_UP,ECHO> mtu 16 qdisc pfifo_fast state UP mode DEFAULT group default qlen 10
    link/can  promiscuity 0 minmtu 0 maxmtu 0
    can state ERROR-ACTIVE (berr-counter tx 0 rx 0) restart-ms 100
\t  bitrate 1000000 sample-point 0.750
\t  tq 50 prop-seg 7 phase-seg1 7 phase-seg2 5 sjw 1
"""
CAN0_DOWN_500K = CAN0_UP.replace("NOARP,UP,LOWER_UP,ECHO", "NOARP,ECHO").replace(
    "state UP", "state DOWN").replace("bitrate 1000000", "bitrate 500000").replace("restart-ms 100", "restart-ms 0")
VCAN0 = """\
4: vcan0: <NOARP,UP,LOWER_UP> mtu 72 qdisc noqueue state UNKNOWN mode DEFAULT group default qlen 1000
    link/can  promiscuity 0 minmtu 0 maxmtu 0
    vcan numtxqueues 1 numrxqueues 1 gso_max_size 65536 gso_max_segs 65535
"""


def run_script(name: str, *args: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([str(DEPLOY / name), *args], env=env, capture_output=True, text=True)


def test_can_up_leaves_an_interface_already_up_at_the_bit_rate_alone(tmp_path):
    env, log = fake_ip(tmp_path, CAN0_UP)
    result = run_script("can-up.sh", "can0", "1000000", env=env)
    assert result.returncode == 0, result.stderr
    assert calls(log) == []


def test_can_up_configures_the_bit_rate_and_bus_off_restart_then_brings_it_up(tmp_path):
    env, log = fake_ip(tmp_path, CAN0_DOWN_500K)
    result = run_script("can-up.sh", "can0", "1000000", env=env)
    assert result.returncode == 0, result.stderr
    assert calls(log) == ["link set dev can0 type can bitrate 1000000 restart-ms 100",
                          "link set dev can0 up"]


def test_can_up_takes_an_interface_down_to_change_its_bit_rate(tmp_path):
    env, log = fake_ip(tmp_path, CAN0_UP.replace("bitrate 1000000", "bitrate 500000"))
    result = run_script("can-up.sh", "can0", "1000000", env=env)
    assert result.returncode == 0, result.stderr
    assert calls(log)[0] == "link set dev can0 down"


def test_can_up_names_a_missing_interface(tmp_path):
    env, log = fake_ip(tmp_path, None)
    result = run_script("can-up.sh", "can0", "1000000", env=env)
    assert result.returncode == 1
    assert "no network interface 'can0'" in result.stderr
    assert calls(log) == []


def test_can_up_refuses_a_vcan_interface_and_a_bad_bit_rate(tmp_path):
    env, _ = fake_ip(tmp_path, VCAN0)
    result = run_script("can-up.sh", "vcan0", "1000000", env=env)
    assert result.returncode == 1 and "vcan-up.sh" in result.stderr
    assert run_script("can-up.sh", "can0", "fast", env=env).returncode == 2
    result = run_script("can-up.sh", "can0", "2000000", env=env)
    assert result.returncode == 1 and "10000..1000000" in result.stderr


def test_vcan_up_only_brings_an_existing_vcan_up(tmp_path):
    env, log = fake_ip(tmp_path, VCAN0)
    result = run_script("vcan-up.sh", env=env)
    assert result.returncode == 0, result.stderr
    assert calls(log) == ["link set dev vcan0 up"]


def test_vcan_up_creates_vcan0_when_missing(tmp_path):
    env, log = fake_ip(tmp_path, None)
    result = run_script("vcan-up.sh", env=env)
    assert result.returncode == 0, result.stderr
    assert calls(log)[-2:] == ["link add dev vcan0 type vcan", "link set dev vcan0 up"]


def test_vcan_up_refuses_a_real_can_interface_of_that_name(tmp_path):
    env, log = fake_ip(tmp_path, CAN0_UP)
    result = run_script("vcan-up.sh", "can0", env=env)
    assert result.returncode == 1 and "not a vcan" in result.stderr
    assert calls(log) == []


# --- install.sh -----------------------------------------------------------------------------

def install(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(DEPLOY / "install.sh"), *args], env=env, capture_output=True, text=True)


def test_install_dry_run_changes_nothing_and_enables_nothing(tmp_path):
    result = install("--dry-run", "--root", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert list(tmp_path.iterdir()) == []
    planned = result.stdout
    for path in ("/etc/systemd/system/elsd.service", "/etc/elsd/elsd.yaml",
                 "/etc/systemd/network/80-can0.network", "/etc/security/limits.d/99-elsd-realtime.conf"):
        assert f"{tmp_path}{path}" in planned, path
    assert "/opt/elsd/bin/pip install" in planned
    commands = [line for line in planned.splitlines() if line.startswith("would run:")]
    assert not [c for c in commands if re.search(r"\b(enable|start|restart)\b", c)]
    assert "plant-emulator" not in planned


def test_install_keeps_an_existing_configuration(tmp_path):
    (tmp_path / "etc" / "elsd").mkdir(parents=True)
    (tmp_path / "etc" / "elsd" / "elsd.yaml").write_text("schema: elsd-config/1\n")
    result = install("--dry-run", "--root", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "keeping the existing /etc/elsd/elsd.yaml" in result.stdout
    assert f"{tmp_path}/etc/elsd/elsd.yaml" not in result.stdout


def test_install_enables_only_when_asked(tmp_path):
    result = install("--dry-run", "--enable", "--root", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert f"systemctl --root={tmp_path} enable systemd-networkd.service elsd.service" in result.stdout


def test_install_refuses_an_unknown_option():
    result = install("--autostart")
    assert result.returncode == 2 and "unknown option" in result.stderr


@pytest.fixture
def staged_root(tmp_path):
    """A real install.sh run into a temporary root, with `chroot` (users, chown, pip) replaced
    by a stand-in that logs: the files are real, nothing touches this machine's users or venvs."""
    if os.geteuid() != 0:
        pytest.skip("install.sh refuses to run (without --dry-run) as a user other than root")

    def stage(*args: str) -> tuple[Path, list[str]]:
        root = tmp_path / "root"
        root.mkdir(exist_ok=True)
        bin_dir = tmp_path / "bin"
        bin_dir.mkdir(exist_ok=True)
        log = tmp_path / "chroot.log"
        (bin_dir / "chroot").write_text(f'#!/bin/sh\necho "$*" >> {log}\n')
        (bin_dir / "chroot").chmod(0o755)
        env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}")
        result = install("--root", str(root), *args, env=env)
        assert result.returncode == 0, result.stderr
        return root, calls(log)

    return stage


def test_staged_install_writes_units_config_and_limits_with_their_modes(staged_root):
    root, commands = staged_root()
    assert (root / "etc/systemd/system/elsd.service").read_text() == (UNITS / "elsd.service").read_text()
    assert stat.S_IMODE((root / "etc/elsd/elsd.yaml").stat().st_mode) == 0o640
    assert stat.S_IMODE((root / "etc/elsd").stat().st_mode) == 0o750
    assert (root / "etc/security/limits.d/99-elsd-realtime.conf").exists()
    assert not (root / "etc/systemd/system/plant-emulator.service").exists()
    assert os.readlink(root / "usr/local/bin/elsd") == "/opt/elsd/bin/elsd"
    assert f"{root} chown root:elsd /etc/elsd/elsd.yaml" in commands
    assert any(c.startswith(f"{root} /opt/elsd/bin/pip install") for c in commands)
    assert (f"{root} runuser -u elsd -- env XDG_CACHE_HOME=/var/cache/elsd /opt/elsd/bin/python "
            "-m elsd.precompile") in commands
    assert not (root / "var/tmp/elsd-install").exists()


def test_staged_install_for_the_emulator_bench_binds_the_daemon_to_vcan0(staged_root):
    from elsd.daemon.config import load_config
    root, _ = staged_root("--emulator")
    unit_text = (root / "etc/systemd/system/elsd.service").read_text()
    assert not re.search(r"\bcan0\b", unit_text)
    unit = read_unit(root / "etc/systemd/system/elsd.service")
    assert "sys-subsystem-net-devices-vcan0.device" in values(unit, "Unit", "BindsTo")
    assert load_config(root / "etc/elsd/elsd.yaml").bus.channel == "vcan0"
    assert (root / "etc/systemd/system/plant-emulator.service").exists()
    assert (root / "etc/systemd/network/80-vcan0.netdev").exists()


def test_staged_install_never_replaces_the_operators_configuration(staged_root):
    root, _ = staged_root()
    config = root / "etc/elsd/elsd.yaml"
    config.write_text(config.read_text().replace("priority: 80", "priority: 70"))
    staged_root()
    assert "priority: 70" in config.read_text()


# --- systemd-analyze verify -------------------------------------------------------------------

SYSTEM_UNITS = Path("/usr/lib/systemd/system")


def verify_root(tmp_path: Path, units: list[Path]) -> Path:
    """A root holding the system's own units, these units, and stand-ins for the programs they
    run: `systemd-analyze verify --root` then checks our units alone, not this machine's /opt."""
    root = tmp_path / "verify-root"
    (root / "usr/lib/systemd").mkdir(parents=True)
    shutil.copytree(SYSTEM_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    for link in ("lib", "bin", "sbin"):
        (root / link).symlink_to(f"usr/{link}")
    (root / "usr/bin").mkdir()
    (root / "usr/sbin").mkdir()
    (root / "opt/elsd/bin").mkdir(parents=True)
    for program in ("usr/bin/kill", "opt/elsd/bin/elsd", "opt/elsd/bin/plant-emulator"):
        (root / program).write_text("#!/bin/sh\n")
        (root / program).chmod(0o755)
    (root / "etc/systemd/system").mkdir(parents=True)
    for unit in units:
        shutil.copy(unit, root / "etc/systemd/system" / unit.name)
    return root


def systemd_analyze_verify(root: Path, names: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(["systemd-analyze", "verify", "--man=no", f"--root={root}", *names],
                          capture_output=True, text=True)


needs_systemd_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None or not SYSTEM_UNITS.is_dir(),
    reason="systemd-analyze (package systemd) is not installed")


@needs_systemd_analyze
def test_systemd_analyze_verify_accepts_the_units(tmp_path):
    units = sorted(UNITS.glob("*.service"))
    root = verify_root(tmp_path, units)
    result = systemd_analyze_verify(root, [u.name for u in units])
    # verify exits 0 on unknown keys and unparsable values too; it only says so.
    assert result.returncode == 0 and result.stderr == "" and result.stdout == "", result.stderr


@needs_systemd_analyze
def test_systemd_analyze_verify_would_report_a_mistake(tmp_path):
    broken = tmp_path / "elsd.service"
    broken.write_text((UNITS / "elsd.service").read_text().replace("Restart=on-failure", "Restart=sometimes"))
    root = verify_root(tmp_path, [broken])
    assert "sometimes" in systemd_analyze_verify(root, ["elsd.service"]).stderr


@needs_systemd_analyze
def test_systemd_analyze_verify_accepts_the_emulator_benchs_daemon_unit(tmp_path, staged_root):
    staged, _ = staged_root("--emulator")
    root = verify_root(tmp_path, [staged / "etc/systemd/system/elsd.service",
                                  staged / "etc/systemd/system/plant-emulator.service"])
    result = systemd_analyze_verify(root, ["elsd.service", "plant-emulator.service"])
    assert result.returncode == 0 and result.stderr == "", result.stderr


# --- the whole deployment under systemd, in a VM ------------------------------------------------

@pytest.mark.skipif(os.environ.get("ELSD_DEPLOY_VM") != "1",
                    reason="boots a QEMU guest for 20..30 minutes: set ELSD_DEPLOY_VM=1 (as root)")
def test_vm_the_installed_deployment_works_under_systemd():
    result = subprocess.run([str(DEPLOY.parent / "tests" / "vm" / "run_deploy_check.sh")], capture_output=True,
                            text=True)
    if result.returncode == 77:
        pytest.skip(result.stderr.strip().splitlines()[-1])
    failed = [line for line in result.stdout.splitlines() if line.startswith("FAIL")]
    assert result.returncode == 0, "\n".join(failed) or result.stderr[-2000:]

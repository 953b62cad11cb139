"""The command line as a user meets it (issue 9, §2 and §4): outputs are checked before any work,
with one line naming the path and the reason and exit status 2, and nothing is left behind; the
conventions of a CLI (--version, options before or after positionals, the subcommand's own usage,
--help everywhere, no carriage-return progress in a log file).

The paths are ones that really fail here, as root: /proc refuses new files (ENOENT), /sys refuses
them with EACCES, a path under a regular file fails with ENOTDIR.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from elsd.daemon.control_socket import ControlServer
from elsd.daemon.state import State
from tests.support.loop_bench import BenchDrive, start_in_fault

EXIT_USAGE = 2


def elsd(*args: str, cwd: Path | None = None, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "elsd.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def assert_refused(result: subprocess.CompletedProcess, path: str, reason: str) -> None:
    assert result.returncode == EXIT_USAGE, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, "one line, before any work (no progress, no traceback): " + result.stderr
    assert path in lines[0] and reason in lines[0], lines[0]


# --- §2 outputs checked before any work -----------------------------------------------------------

def unwritable_file_cases(tmp_path: Path) -> list[tuple[str, str]]:
    (tmp_path / "regular").write_text("a file, not a folder\n")
    (tmp_path / "folder").mkdir()
    return [("/proc/x.yaml", "No such file or directory"),
            ("/sys/x.yaml", "Permission denied"),
            (f"{tmp_path}/regular/x.yaml", "Not a directory"),
            (f"{tmp_path}/folder", "is a folder"),
            (f"{tmp_path}/missing/x.yaml", "does not exist")]


def test_tune_refuses_an_unwritable_out_before_tuning(tmp_path):
    for path, reason in unwritable_file_cases(tmp_path):
        # the default budget: were the check after the tuning, the run would print its progress
        assert_refused(elsd("tune", "--controller", "stsmc", "--out", path), path, reason)


def test_tune_refuses_when_a_convergence_file_beside_out_cannot_be_written(tmp_path):
    (tmp_path / "g.convergence.png").mkdir()
    result = elsd("tune", "--controller", "stsmc", "--out", str(tmp_path / "g.yaml"))
    assert_refused(result, str(tmp_path / "g.convergence.png"), "is a folder")
    assert not (tmp_path / "g.yaml").exists()


def unwritable_folder_cases(tmp_path: Path) -> list[tuple[str, str]]:
    (tmp_path / "regular").write_text("a file, not a folder\n")
    return [("/proc/out", "No such file or directory"),
            ("/sys/out", "Permission denied"),
            (f"{tmp_path}/regular", "exists and is not a folder"),       # mkdir: FileExistsError
            (f"{tmp_path}/regular/a/b", "is not a folder")]              # mkdir: NotADirectoryError


def test_experiment_refuses_an_unwritable_out(tmp_path):
    for path, reason in unwritable_folder_cases(tmp_path):
        assert_refused(elsd("experiment", "step", "--out", path), path, reason)


def test_experiment_with_a_missing_gains_dir_leaves_no_folder(tmp_path):
    out = tmp_path / "new" / "exp"
    result = elsd("experiment", "compare", "--gains-dir", "/nonexistent", "--out", str(out))
    assert_refused(result, "/nonexistent/stsmc_gwo.yaml", "No such file or directory")
    assert not (tmp_path / "new").exists()


def test_run_refuses_an_unwritable_out(tmp_path):
    for path, reason in unwritable_folder_cases(tmp_path):
        assert_refused(elsd("run", "--out", path), path, reason)


def test_run_refuses_an_unwritable_output_dir_of_its_config(tmp_path):
    config = tmp_path / "elsd.yaml"
    config.write_text(yaml.safe_dump({"schema": "elsd-config/1", "output_dir": "/sys/runs"}))
    assert_refused(elsd("run", "--config", str(config)), "/sys/runs", "Permission denied")
    assert "output_dir" in elsd("run", "--config", str(config)).stderr


def test_run_refuses_an_unwritable_control_socket_of_its_config(tmp_path):
    config = tmp_path / "elsd.yaml"
    config.write_text(yaml.safe_dump({"schema": "elsd-config/1", "control_socket": "/proc/elsd.sock"}))
    result = elsd("run", "--config", str(config), "--out", str(tmp_path / "run"))
    assert_refused(result, "/proc/elsd.sock", "No such file or directory")
    assert "control_socket" in result.stderr and not (tmp_path / "run").exists()


def test_plant_emulator_refuses_an_unwritable_summary_before_it_starts(tmp_path):
    result = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "--summary", "/sys/summary.json",
                             "--bus-interface", "unix", "--bus-channel", str(tmp_path / "no-hub")],
                            capture_output=True, text=True, timeout=60)
    assert_refused(result, "/sys/summary.json", "Permission denied")


def test_run_without_a_hub_leaves_no_folder(tmp_path):
    config = tmp_path / "elsd.yaml"
    config.write_text(yaml.safe_dump({"schema": "elsd-config/1", "output_dir": str(tmp_path / "runs"),
                                      "bus": {"interface": "unix", "channel": str(tmp_path / "no-hub")}}))
    nested = elsd("run", "--config", str(config), "--autostart", "--out", str(tmp_path / "a" / "b"))
    default = elsd("run", "--config", str(config), "--autostart")
    for result in (nested, default):
        assert result.returncode == 1 and "no hub" in result.stderr, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsd.yaml"], "no run folder, no parent made"


# --- §4 CLI conventions ------------------------------------------------------------------------

def test_both_commands_print_their_version():
    import elsd as package
    for command in (["-m", "elsd.cli"], ["-m", "plant_emulator.cli"]):
        result = subprocess.run([sys.executable, *command, "--version"], capture_output=True, text=True)
        assert result.returncode == 0 and result.stdout.strip().endswith(package.__version__), result


class FakeDaemon:
    """A control socket that records what it was asked and answers ok."""

    def __init__(self, path: Path):
        self.requests: list[dict] = []
        self.server = ControlServer(path, lambda request: self.requests.append(request) or {"ok": True})
        self.server.start()


@pytest.mark.parametrize("args", [
    ["ctl", "start", "--socket", "{sock}", "rated-step"],
    ["ctl", "start", "--duration", "2", "rated-step", "--socket", "{sock}"],
    ["ctl", "--socket", "{sock}", "start", "--duration", "2", "rated-step"],
])
def test_ctl_options_go_before_or_after_the_profile(tmp_path, args):
    sock = tmp_path / "elsd.sock"
    daemon = FakeDaemon(sock)
    try:
        result = elsd(*[a.replace("{sock}", str(sock)) for a in args])
    finally:
        daemon.server.close()
    assert result.returncode == 0, result.stderr
    assert daemon.requests[0]["cmd"] == "start" and daemon.requests[0]["profile"] == "rated-step"
    assert daemon.requests[0].get("duration_s", 2.0) == 2.0


def test_a_usage_error_shows_the_subcommands_usage():
    result = elsd("ctl", "start", "rated-step", "extra")
    assert result.returncode == EXIT_USAGE
    assert "usage: elsd ctl" in result.stderr and "unrecognized arguments: extra" in result.stderr


def test_precompile_help_shows_help_and_compiles_nothing():
    result = subprocess.run([sys.executable, "-m", "elsd.precompile", "--help"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0 and "usage:" in result.stdout
    assert "compiled" not in result.stdout


def test_tune_progress_into_a_file_has_no_carriage_returns(tmp_path):
    log = tmp_path / "tune.log"
    with open(log, "w") as stderr:
        result = subprocess.run([sys.executable, "-m", "elsd.cli", "tune", "--controller", "pid",
                                 "--agents", "4", "--iterations", "3", "--seed", "1",
                                 "--out", str(tmp_path / "g.yaml")], stdout=subprocess.DEVNULL, stderr=stderr)
    assert result.returncode == 0
    text = log.read_text()
    assert "\r" not in text
    assert [line.split(":")[0] for line in text.splitlines()] == [f"GWO iteration {k}/3" for k in (1, 2, 3)]


def test_start_refused_in_fault_says_how_the_fault_is_cleared():
    loop, request = start_in_fault(BenchDrive())
    assert loop.state is State.FAULT and request.reply["ok"] is False
    assert "restart" in request.reply["error"] and "docs/operations.md" in request.reply["error"]

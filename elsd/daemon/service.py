"""`elsd run`: the daemon wired together. Opens the bus and the recorder (telemetry and CAN
log, in child processes), builds the drive adapter, the controller, the loop and the control
server, and closes them again; the session (elsd/daemon/session.py) runs the threads and the
signals, summary.json is elsd/daemon/summary.py's. Everything is validated before anything
starts.

Threads and what each may cost the loop: the loop thread runs under SCHED_FIFO with the cyclic
GC off. The daemon process holds no other thread that works often: the main thread wakes every
session.MAIN_TICK_S, the control server's threads (one per client) on a request; rerun and the CAN log's formatting run in the
recorder process because they hold the GIL for milliseconds (elsd/daemon/recorder.py).
sys.setswitchinterval(session.SWITCH_INTERVAL_S) bounds how long the loop waits for the GIL when it
wakes while another thread runs.

Exit status (docs/operations.md): EXIT_OK after an orderly stop with complete records,
EXIT_FAULT if the session ended in FAULT or the bus failed (whatever the records),
2 for a configuration error (cli.main), nothing started, EXIT_RECORDS_INCOMPLETE after
an orderly stop with a record incomplete: a recorder child died or rows or frames were lost
(not for the telemetry alone when `telemetry.optional` is true).
"""
from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can

from elsd.bus import open_bus
from elsd.control import Controller, actuator_model, drive_model
from elsd.daemon.config import SOCKET_PATH_MAX, DaemonConfig, control_options
from elsd.daemon.control_socket import ControlServer
from elsd.daemon.drive import DbcDrive, ElsCanDrive
from elsd.daemon.loop import ROW_FIELDS, ControlLoop, Request
from elsd.daemon.profile import check_duration, check_profile
from elsd.daemon.recorder import WRITER_NAMES, Recorder
from elsd.daemon.session import (  # noqa: F401  (EXIT_*: the CLI's and demo's names)
    EXIT_FAULT, EXIT_OK, EXIT_RECORDS_INCOMPLETE, Session,
)
from elsd.daemon.state import Limits, State, utc_text
from elsd.daemon.summary import SummaryWriter
from elsd.output_paths import first_missing
from elsd.records import describe_write_error, write_error
from elsd.rt import CpuLatencyRequest
from elsd.schema import ConfigError

DEFAULT_PROFILE = "rated-sine-1hz"
FILES = {"summary": "summary.json", "log": "elsd.log", "rrd": "telemetry.rrd", "can_log": "can.log",
         "socket": "elsd.sock"}


@dataclass(frozen=True)
class RunOptions:
    out: Path
    profile: str
    duration_s: float | None
    autostart: bool


def check_options(config: DaemonConfig, options: RunOptions) -> Path:
    """Everything `run` needs that can be wrong, checked before anything starts; the socket path."""
    check_profile(options.profile)
    check_duration(options.duration_s, config.period_s, "--duration")
    out = options.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if (out / FILES["summary"]).exists():
        raise ConfigError(f"--out {out}: holds {FILES['summary']} of an earlier run; "
                          f"choose another folder (nothing is overwritten)")
    if options.autostart:
        check_free_space(config, out, run_duration_s(options.profile, options.duration_s))
    socket_path = config.control_socket or out / FILES["socket"]
    if len(str(socket_path.absolute())) > SOCKET_PATH_MAX:
        raise ConfigError(f"control socket {socket_path.absolute()}: longer than {SOCKET_PATH_MAX} "
                          f"bytes (the Unix socket limit); set control_socket in {config.source}")
    return socket_path


# What a run writes per second, measured: `elsd demo --duration 4` (1 kHz, the DBC drive, the
# loopback bus) left a telemetry.rrd of 1,098,130 bytes for 4,098 rows (268 B a row, the
# blueprint included) and a can.log of 931,891 bytes for 20,535 frames (45.4 B a frame, 5.0
# frames a period). The estimate takes these per period, with a margin for the rest of the
# bus's traffic and the text of longer timestamps.
TELEMETRY_BYTES_PER_ROW = 270
CAN_LOG_BYTES_PER_PERIOD = 5 * 46
FREE_SPACE_MARGIN = 1.5            # x the estimate
RUN_OVERHEAD_S = 4.0               # ARMED (<= ARM_TIMEOUT_S = 2 s), the stop, the close: seconds
                                   # recorded beyond the profile's duration
RESERVE_BYTES = 256 * 1024         # kept free in the run folder (a file) for the final summary.json
                                   # and elsd.log's last lines, released only for them
RESERVE_FILE = ".elsd-reserve"


def run_duration_s(profile: str, duration_s: float | None) -> float:
    """How long a run of `profile` plays: --duration, or the profile's own."""
    from elsd.scenario import get_scenario
    return duration_s if duration_s is not None else get_scenario(profile).duration_s


def bytes_needed(config: DaemonConfig, duration_s: float) -> int:
    """The free space a run of duration_s needs: what the recorders write at the measured rates
    (TELEMETRY_BYTES_PER_ROW, CAN_LOG_BYTES_PER_PERIOD) x FREE_SPACE_MARGIN, plus the reserve."""
    per_period = ((TELEMETRY_BYTES_PER_ROW if config.telemetry.rrd else 0)
                  + (CAN_LOG_BYTES_PER_PERIOD if config.can_log else 0))
    periods = (duration_s + RUN_OVERHEAD_S) / config.period_s
    return round(per_period * periods * FREE_SPACE_MARGIN) + RESERVE_BYTES


def check_free_space(config: DaemonConfig, out: Path, duration_s: float) -> None:
    """ConfigError, one line with the free and the needed bytes, if the file system of `out`
    (or of its nearest existing folder) has not room for a run of duration_s."""
    folder = out
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    free = shutil.disk_usage(folder).free
    needed = bytes_needed(config, duration_s)
    if free < needed:
        raise ConfigError(
            f"not enough free space for the records in {out}: {free:,} bytes free, {needed:,} "
            f"needed for a {duration_s:g} s run at {1 / config.period_s:g} Hz (the telemetry and "
            f"the CAN log's measured rates x {FREE_SPACE_MARGIN:g}, docs/operations.md); free "
            f"space or shorten the run")


class Service:
    """The running daemon: owns the loop and the shell around it."""

    def __init__(self, config: DaemonConfig, options: RunOptions, socket_path: Path):
        self.config = config
        self.options = options
        self.out = options.out
        self.socket_path = socket_path
        self.wall_start = time.time()
        self.t0_ns = time.monotonic_ns()
        self._log = None
        self.bus = None
        self.recorder = None
        self.server = None
        self.loop: ControlLoop | None = None
        self.loop_error: BaseException | None = None   # the loop thread's exception (Session)
        self.rt_warnings: list[str] = []
        self.cpu_latency: CpuLatencyRequest | None = None
        self.paths = {name: self.out / file for name, file in FILES.items() if name != "socket"}
        self.paths["socket"] = socket_path
        self.summary = SummaryWriter(config, self.paths, self.wall_start, self.log)
        self.write_errors: list[dict] = []     # the records that failed to write, first first
        self._summary_error: str | None = None  # the last failed write of summary.json, told once
        self._log_failed = False                # elsd.log could not be written ...
        self._log_pending: list[str] = []       # ... these lines wait for the reserve
        self._reserve: Path | None = None

    # --- set-up and tear-down --------------------------------------------------------------

    def open(self, handle_request) -> None:
        """Everything the session needs, opened; handle_request answers the control socket."""
        c = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        # a file size limit (RLIMIT_FSIZE) fails a write with EFBIG instead of killing the daemon
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        self._reserve = _make_reserve(self.out / RESERVE_FILE, RESERVE_BYTES)
        # one write(2) per line, no buffer: a failed write leaves nothing behind to flush later
        self._log = os.open(self.paths["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        slow = c.realtime.time_scale
        switches = control_options(c, c.gain_file)
        self.log(f"elsd {c.controller} at {1 / c.period_s:g} Hz on {c.bus.interface} "
                 f"{c.bus.channel}; gains {c.gain_file_path} (compensation {switches.compensation}, "
                 f"observer {switches.observer}"
                 + (f" {switches.observer_bandwidth_hz:g} Hz" if switches.observer != "none" else "")
                 + f"); config {c.source}"
                 + (f"; SLOW MOTION x{slow:g}: one period every {c.period_s * slow * 1e3:g} ms "
                    f"of wall clock" if slow != 1.0 else ""))
        try:
            self.bus = open_bus({"interface": c.bus.interface, "channel": c.bus.channel},
                                source=f"{c.source}: bus")
        except (can.CanError, OSError, ValueError) as exc:
            raise BusUnavailable(f"cannot open the CAN bus {c.bus.interface} {c.bus.channel}: {exc}") from exc
        self.summary.bus = self.bus
        # The recorder children import their writers (rerun: seconds, a minute in the TCG guest)
        # while this process sets up the drive and compiles the controller; the loop waits for
        # them below. The drive's start-up frames wait in the shared ring meanwhile.
        if c.telemetry.rrd or c.can_log:
            self.recorder = _open_recorder(c, self.paths)
            self.log("recorders: " + ", ".join(f"{WRITER_NAMES[kind]} pid {w.process.pid} -> {w.file}"
                                               for kind, w in self.recorder.writers.items()))
        start = time.monotonic()
        record = self.recorder.canlog.record if self.recorder and self.recorder.canlog else None
        spin = c.realtime.answer_wait == "spin"
        if c.drive.protocol == "cia402":
            from elsd.daemon.cia402_drive import Cia402Drive     # canopen: cia402 daemons only
            drive = Cia402Drive(self.bus, c.drive, c.period_s, recorder=record, spin=spin,
                                where=f"{c.source}: drive", log=self.log)
        else:
            drive = DbcDrive(ElsCanDrive(self.bus, recorder=record, spin=spin))
        drive.configure()       # a CiA 402 drive's SDO start-up: ConfigError on a refusal
        # the command's limit: a CiA 402 drive's own (0x6072 x 0x6076, read at start-up)
        command_max = drive.command_limit if c.drive.protocol == "cia402" else c.limits.command_max_v
        if c.drive.protocol == "cia402":
            self.log(f"CiA 402 drive node {c.drive.node_id} ({c.drive.eds_path}): configured in"
                     f" cyclic synchronous torque, motor torque limit {command_max:g} N*m"
                     f" (plant_params T_m_max {c.params.T_m_max:g} N*m)")
        model = drive_model(c.params, drive.command_quantity)
        controller = Controller(c.controller, c.gain_file.gains, model.loading_model, command_max,
                                c.period_s, options=control_options(c, c.gain_file),
                                actuator=actuator_model(c.params), drive_lag_s=model.drive_lag_s)
        controller.step(0.0, 0.0, 0.0, 0.0)      # compile / load the kernel now, not in the loop
        controller.reset()
        limits = Limits.of(c.params, drive.command_quantity, c.limits.torque_max_nm, command_max,
                           c.supervisor.torque_timeout_periods)
        self.loop = ControlLoop(drive, controller, limits, c.period_s, c.supervisor.ramp_down_s,
                                c.realtime.answer_wait_fraction, c.gain_file_path, c.params.N,
                                ring=self.recorder.ring if self.recorder else None, t0_ns=self.t0_ns,
                                time_scale=c.realtime.time_scale)
        if self.recorder is not None:
            late = self.recorder.wait_ready(max(0.0, RECORDER_READY_S - (time.monotonic() - start)))
            self.log(f"recorders ready in {time.monotonic() - start:.1f} s" if not late else
                     f"recorders not ready after {RECORDER_READY_S:g} s: {', '.join(late)}; what "
                     f"they miss is counted as lost")
        self.server = ControlServer(self.socket_path, self._checking_space(handle_request))
        self.cpu_latency = CpuLatencyRequest(c.realtime.cpu_latency_us)

    def log(self, text: str, wall_s: float | None = None) -> None:
        """One line in elsd.log (and on stderr), stamped with when it happened: a loop event
        is written up to MAIN_TICK_S later, so lines of the loop and of this thread may
        interleave out of order; the stamps are right. A line elsd.log cannot take (a full
        disk) waits for the reserve, released for the final summary (at most LOG_PENDING_MAX)."""
        line = f"{utc_text(time.time() if wall_s is None else wall_s)} {text}"
        with contextlib.suppress(OSError):
            print(f"elsd: {text}", file=sys.stderr, flush=True)
        if self._log is None:
            return
        if self._log_failed:
            if len(self._log_pending) < LOG_PENDING_MAX:
                self._log_pending.append(line)
            return
        try:
            _append_whole(self._log, (line + "\n").encode())
        except OSError as exc:
            self._log_failed = True
            self._log_pending.append(line)
            self.record_failed(write_error(self.paths["log"], exc))

    def record_failed(self, error: dict) -> None:
        """A record of the run cannot be written (error: elsd.records.write_error's): on stderr
        (and in elsd.log if it can still take it) with the file and the errno's text, in
        summary.json `write_errors`, and the run ends: FAULT RECORD_FAILED (the torque unloaded,
        the drive disabled), latched, since the next run would have no records either."""
        if any(e["file"] == error["file"] for e in self.write_errors):
            return
        self.write_errors.append(error)
        text = describe_write_error(error)
        self.log(f"RECORD FAILED: cannot write {text}; " + (
            "the run ends (FAULT, the torque unloaded, the drive disabled); every record is kept "
            "whole up to its last whole entry" if len(self.write_errors) == 1 else
            "(the run is ending on the first write error already)"))
        if self.loop is not None:
            self.loop.commands.append(Request("record_failed", {
                "file": error["file"], "error": error["error"] + (f" ({error['errno']})" if error["errno"] else "")}))

    def write_summary(self, final: bool) -> None:
        """summary.json now; a failing write leaves the previous version, says so on stderr (once
        per error) and ends the run (record_failed). The final one first releases the reserve,
        and elsd.log takes the lines it could not before."""
        if final:
            self._release_reserve()
        failure = self.summary.write(
            self.loop, final, loop_error=self.loop_error, rt_warnings=self.rt_warnings,
            cpu_latency_held=bool(self.cpu_latency and self.cpu_latency.held),
            recorder=self.recorder, write_errors=self.write_errors, log_complete=not self._log_failed)
        if failure is None:
            if self._summary_error is not None:
                self.log(f"{self.paths['summary']} written again"
                         + (" (final)" if final else ""))
            self._summary_error = None
            return
        if str(failure) != self._summary_error:
            self._summary_error = str(failure)
            self.log(f"cannot write {self.paths['summary']} ({'final' if final else 'checkpoint'}): "
                     f"{failure}; the previous version stands (no temporary file left)")
        self.record_failed(write_error(self.paths["summary"], failure))

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            with contextlib.suppress(OSError):
                self._reserve.unlink()
            self._reserve = None
        if self._log_failed and self._log is not None:
            self._log_failed = False
            pending, self._log_pending = self._log_pending, []
            try:
                _append_whole(self._log, "".join(line + "\n" for line in pending).encode())
            except OSError as exc:
                self._log_failed = True
                with contextlib.suppress(OSError):
                    print(f"elsd: cannot write {self.paths['log']} even after releasing the "
                          f"reserve: {exc}; its last {len(pending)} lines are on stderr only",
                          file=sys.stderr, flush=True)

    def _checking_space(self, handle_request):
        """The control socket's handler, with a `start` refused (one line, nothing changed)
        while the run folder has not the free space the run needs (check_free_space). A start
        the session refuses anyway (outside IDLE, its duration out of bounds) gets the session's
        refusal, which names the reason (profile.build_run, in its order)."""
        def handle(request: dict) -> dict:
            if request.get("cmd") == "start" and self.loop.state is State.IDLE:
                duration = request.get("duration_s")
                profile = request.get("profile") or self.options.profile
                try:
                    check_duration(duration, self.config.period_s)
                    run_s = run_duration_s(profile, duration)
                except (ConfigError, KeyError, ValueError):
                    run_s = None        # a bad profile or duration: the session's refusal
                try:
                    if run_s is not None:
                        check_free_space(self.config, self.out, run_s)
                except ConfigError as exc:
                    self.log(f"start refused: {exc}")
                    return {"ok": False, "error": str(exc)}
                except OSError:
                    pass
            return handle_request(request)
        return handle

    def close_recorders(self) -> None:
        """Finalize the .rrd and the CAN log, so their counters in summary.json are final."""
        if self.recorder:
            try:
                self._report_dead(self.recorder.close(self._cycle()))
            except Exception as exc:
                self.log(f"closing the recorder: {type(exc).__name__}: {exc}")

    def check_recorders(self) -> None:
        if self.recorder:
            self._report_dead(self.recorder.check(self._cycle()))

    def _report_dead(self, writers) -> None:
        """A recorder child died: the event in elsd.log, in the telemetry's text log if the
        telemetry lives on, and (through recordings) in summary.json, written now. One that
        died of a write error (a full disk) ends the run (record_failed)."""
        for writer in writers:
            if writer.write_error:
                self.record_failed(writer.write_error)
            lost = "row" if writer.kind == "telemetry" else "frame"
            text = f"{writer.describe()}; every {lost} it did not save is lost (counted in summary.json)"
            self.log(f"RECORDS INCOMPLETE: {text}")
            self.recorder.post_event(text, "ERROR", cycle=self._cycle(),
                                     t_s=(time.monotonic_ns() - self.t0_ns) * 1e-9)
        if writers and self.loop:
            self.write_summary(final=False)

    def _cycle(self) -> int | None:
        return self.loop.cycle if self.loop else None

    def records_incomplete(self) -> list[str]:
        """The records whose loss makes the exit status EXIT_RECORDS_INCOMPLETE."""
        if not self.recorder:
            return []
        return [kind for kind in self.recorder.incomplete()
                if not (kind == "telemetry" and self.config.telemetry.optional)]

    def close(self) -> None:
        self.close_recorders()
        for closer in (self.server and self.server.close, self.bus and self.bus.shutdown):
            if closer:
                try:
                    closer()
                except Exception as exc:          # report, and close the rest anyway
                    self.log(f"closing: {type(exc).__name__}: {exc}")
        if self.cpu_latency:
            self.cpu_latency.release()
        self._release_reserve()
        if self._log is not None:
            os.close(self._log)
            self._log = None

class BusUnavailable(RuntimeError):
    pass


LOG_PENDING_MAX = 1000     # lines of elsd.log kept in memory while it cannot be written


def _make_reserve(path: Path, size: int) -> Path | None:
    """A file of `size` bytes allocated on the disk (not sparse), to be removed when the final
    summary.json and elsd.log need its room; None if the disk has not even that."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.posix_fallocate(fd, 0, size)
        finally:
            os.close(fd)
    except OSError as exc:
        with contextlib.suppress(OSError):
            path.unlink()
        print(f"elsd: no reserve for the final summary in {path.parent}: {exc}", file=sys.stderr,
              flush=True)
        return None
    return path


def _append_whole(fd: int, data: bytes) -> None:
    """Append `data` to the file open at `fd` (O_APPEND), or leave the file as it was and raise
    the OSError (a full disk may take part of a write: that part is cut off again)."""
    start = os.lseek(fd, 0, os.SEEK_END)
    done = 0
    try:
        while done < len(data):
            n = os.write(fd, data[done:])
            if n == 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            done += n
    except OSError:
        if done:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)
        raise


RECORDER_READY_S = 120.0   # the loop starts once the recorders have their files open (or died):
                           # seconds on the host, up to a minute to import rerun in the TCG guest
RING_S = 2.0               # the shared rings hold this long of rows and frames (the recorders
                           # drain them every 50 ms and 10 ms)
MIN_FRAME_BITS = 50        # shortest classic frame: 47 bits with no data and no stuffing, + 3 IFS


def _open_recorder(config: DaemonConfig, paths: dict):
    """Telemetry and CAN log in child processes (elsd/daemon/recorder.py says why)."""
    periods = round(RING_S / config.period_s)
    bus = config.bus
    # frames: as many as the bus can carry (foreign traffic included), so the CAN log is complete
    frames = round(config.bus.bitrate / MIN_FRAME_BITS * RING_S)
    return Recorder(ROW_FIELDS, periods, frames,
                    rrd=paths["rrd"] if config.telemetry.rrd else None,
                    can_log=paths["can_log"] if config.can_log else None,
                    can_channel=bus.channel if bus.interface == "socketcan" else f"{bus.interface}0",
                    recording_id=f"elsd-{paths['rrd'].parent.name}",
                    spawn=config.telemetry.spawn, connect=config.telemetry.connect,
                    log_path=paths["log"].with_name("recorder.log"))


def run(config: DaemonConfig, options: RunOptions) -> int:
    socket_path = check_options(config, options)
    created = first_missing(options.out)
    service = Service(config, options, socket_path)
    session = Session(service)
    session.catch_signals()
    try:
        service.open(session.handle)
    except (BusUnavailable, ConfigError) as exc:
        # BusUnavailable: exit 1; ConfigError (a CiA 402 drive refused its start-up, nothing
        # enabled): exit 2, the CLI prints the one line
        if isinstance(exc, BusUnavailable):
            service.log(str(exc))
        service.close()
        if created is not None:       # a refused run leaves no folder behind (the reason: stderr)
            shutil.rmtree(created)
        if isinstance(exc, ConfigError):
            raise
        return 1
    try:
        return session.serve()
    finally:
        service.close()

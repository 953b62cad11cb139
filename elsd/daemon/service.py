"""`elsd run`: the imperative shell around the loop. Opens the bus and the recorder (telemetry
and CAN log, in a child process), starts the loop thread (real-time) and the control-socket
thread, and in the main thread handles signals, writes the text log and summary.json.
Everything is validated before anything starts.

Threads and what each may cost the loop: the loop thread runs under SCHED_FIFO with the cyclic
GC off. The daemon process holds no other thread that works often: the main thread wakes every
MAIN_TICK_S, the control server on a request; rerun and the CAN log's formatting run in the
recorder process because they hold the GIL for milliseconds (elsd/daemon/recorder.py).
sys.setswitchinterval(SWITCH_INTERVAL_S) bounds how long the loop waits for the GIL when it
wakes while another thread runs.

Signals: SIGTERM, SIGINT -> orderly stop (ramp to zero, disable, flush, summary, exit 0);
SIGHUP -> reload the gain file (validated completely first, same controller type only).
Exit status (docs/operations.md): EXIT_OK after an orderly stop with complete records,
EXIT_FAULT if the session ended in FAULT or the bus failed (whatever the records),
2 for a configuration error (cli.main), nothing started, EXIT_RECORDS_INCOMPLETE after
an orderly stop with a record incomplete: a recorder child died or rows or frames were lost
(not for the telemetry alone when `telemetry.optional` is true).
"""
from __future__ import annotations

import contextlib
import gc
import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can

from elsd.bus import open_bus
from elsd.control import Controller, actuator_model
from elsd.daemon import reload as gain_reload
from elsd.daemon.config import SOCKET_PATH_MAX, DaemonConfig, control_options
from elsd.daemon.control_socket import ControlServer
from elsd.daemon.drive import ElsCanDrive, drive_fault_names
from elsd.daemon.loop import ROW_FIELDS, STEADY_FROM_S, ControlLoop, Profile, Request, RunRecord
from elsd.daemon.recorder import WRITER_NAMES, Recorder
from elsd.daemon.state import Fault, Limits, State, format_detail, utc_text
from elsd.output_paths import first_missing
from elsd.rt import CpuLatencyRequest, LoopStats, PeriodicClock, gc_suspended, prepare_realtime
from elsd.sim.scenario import SCENARIOS, get_scenario
from plant_emulator.params import ConfigError

SUMMARY_SCHEMA = "elsd-summary/1"
MAIN_TICK_S = 0.1
SUMMARY_CHECKPOINT_S = 0.25  # summary.json is rewritten this often (atomically), so a daemon
                             # killed outright still leaves the record of the run so far
SWITCH_INTERVAL_S = 50e-6
REQUEST_TIMEOUT_S = 2.0
SHUTDOWN_MARGIN_S = 2.0
DEFAULT_PROFILE = "rated-sine-1hz"
EXIT_OK, EXIT_FAULT, EXIT_RECORDS_INCOMPLETE = 0, 1, 3    # 2: a configuration error (cli.main)
FILES = {"summary": "summary.json", "log": "elsd.log", "rrd": "telemetry.rrd", "can_log": "can.log",
         "socket": "elsd.sock"}


@dataclass(frozen=True)
class RunOptions:
    out: Path
    profile: str
    duration_s: float | None
    autostart: bool


def check_profile(name: str) -> None:
    """Only scenarios a bench can play: closed loop, with the drive's limits."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown profile {name!r}; known: "
                          f"{', '.join(n for n in sorted(SCENARIOS) if playable(n))}")
    if not playable(name):
        raise ConfigError(f"profile {name!r} is offline only: "
                          + ("it runs with U_d = 0 (open loop)" if not SCENARIOS[name].loading_enabled
                             else "it ignores the drive's voltage limit (beyond the bench's ratings)"))


def playable(name: str) -> bool:
    s = SCENARIOS[name]
    return s.loading_enabled and s.limits


def check_options(config: DaemonConfig, options: RunOptions) -> Path:
    """Everything `run` needs that can be wrong, checked before anything starts; the socket path."""
    check_profile(options.profile)
    if options.duration_s is not None and not options.duration_s > 0:
        raise ConfigError(f"--duration {options.duration_s}: must be > 0 s")
    out = options.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if (out / FILES["summary"]).exists():
        raise ConfigError(f"--out {out}: holds {FILES['summary']} of an earlier run; "
                          f"choose another folder (nothing is overwritten)")
    socket_path = config.control_socket or out / FILES["socket"]
    if len(str(socket_path.absolute())) > SOCKET_PATH_MAX:
        raise ConfigError(f"control socket {socket_path.absolute()}: longer than {SOCKET_PATH_MAX} "
                          f"bytes (the Unix socket limit); set control_socket in {config.source}")
    return socket_path


def build_run(config: DaemonConfig, profile: str, duration_s: float | None) -> RunRecord:
    """A run ready to hand to the loop: the profile sampled, fresh statistics (pre-faulted)."""
    check_profile(profile)
    scenario = get_scenario(profile)
    if duration_s is not None:
        scenario = scenario.with_(duration_s=duration_s)
    sig = scenario.signals(config.period_s, config.params)
    wall_period_s = config.period_s * config.realtime.time_scale
    return RunRecord(Profile.from_signals(profile, sig), LoopStats(wall_period_s),
                     LoopStats(wall_period_s), [])


def write_json_atomic(path: Path, doc: dict) -> None:
    """A reader sees the old file or the new one, never half of one; fsynced before the rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as stream:
        json.dump(doc, stream, indent=2, sort_keys=False, default=str)
        stream.write("\n")
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)


class Service:
    """The running daemon: owns the loop and the shell around it."""

    def __init__(self, config: DaemonConfig, options: RunOptions, socket_path: Path):
        self.config = config
        self.options = options
        self.out = options.out
        self.socket_path = socket_path
        self.wall_start = time.time()
        self.t0_ns = time.monotonic_ns()
        self.started_utc = utc_text(self.wall_start)
        self._log = None
        self.bus = None
        self.recorder = None
        self.server = None
        self.loop: ControlLoop | None = None
        self.loop_thread: threading.Thread | None = None
        self.loop_error: BaseException | None = None
        self.loop_ready = threading.Event()
        self.rt_warnings: list[str] = []
        self.cpu_latency: CpuLatencyRequest | None = None
        self._reload_requested = False
        self._autostart_done = False
        self.runs_written = 0
        self.paths = {name: self.out / file for name, file in FILES.items() if name != "socket"}
        self.paths["socket"] = socket_path

    # --- set-up and tear-down --------------------------------------------------------------

    def open(self) -> None:
        c = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        self._log = open(self.paths["log"], "a", encoding="utf-8", buffering=1)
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
        if c.telemetry.rrd or c.can_log:
            self.recorder = _open_recorder(c, self.paths)
            self.log("recorders: " + ", ".join(f"{WRITER_NAMES[kind]} pid {w.process.pid} -> {w.file}"
                                               for kind, w in self.recorder.writers.items()))
            start = time.monotonic()
            late = self.recorder.wait_ready(RECORDER_READY_S)
            self.log(f"recorders ready in {time.monotonic() - start:.1f} s" if not late else
                     f"recorders not ready after {RECORDER_READY_S:g} s: {', '.join(late)}; what "
                     f"they miss is counted as lost")
        drive = ElsCanDrive(self.bus, recorder=self.recorder.canlog.record
                            if self.recorder and self.recorder.canlog else None,
                            spin=c.realtime.answer_wait == "spin")
        params = c.params
        controller = Controller(c.controller, c.gain_file.gains, params.loading_model(),
                                c.limits.command_max_v, c.period_s,
                                options=control_options(c, c.gain_file), actuator=actuator_model(params))
        controller.step(0.0, 0.0, 0.0, 0.0)      # compile / load the kernel now, not in the loop
        controller.reset()
        limits = Limits(c.limits.torque_max_nm, c.limits.command_max_v,
                        c.supervisor.torque_timeout_periods)
        self.loop = ControlLoop(drive, controller, limits, c.period_s, c.supervisor.ramp_down_s,
                                c.realtime.answer_wait_fraction, c.gain_file_path, c.params.N,
                                ring=self.recorder.ring if self.recorder else None, t0_ns=self.t0_ns,
                                time_scale=c.realtime.time_scale)
        self.server = ControlServer(self.socket_path, self.handle)
        self.cpu_latency = CpuLatencyRequest(c.realtime.cpu_latency_us)

    def _close_recorders(self) -> None:
        """Finalize the .rrd and the CAN log, so their counters in summary.json are final."""
        if self.recorder:
            try:
                self._report_dead(self.recorder.close(self._cycle()))
            except Exception as exc:
                self.log(f"closing the recorder: {type(exc).__name__}: {exc}")

    def _check_recorders(self) -> None:
        if self.recorder:
            self._report_dead(self.recorder.check(self._cycle()))

    def _report_dead(self, writers) -> None:
        """A recorder child died: the event in elsd.log, in the telemetry's text log if the
        telemetry lives on, and (through recordings) in summary.json, written now."""
        for writer in writers:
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
        self._close_recorders()
        for closer in (self.server and self.server.close, self.bus and self.bus.shutdown):
            if closer:
                try:
                    closer()
                except Exception as exc:          # report, and close the rest anyway
                    self.log(f"closing: {type(exc).__name__}: {exc}")
        if self.cpu_latency:
            self.cpu_latency.release()
        if self._log:
            self._log.close()

    # --- the session -----------------------------------------------------------------------

    def serve(self) -> int:
        """Run until an orderly stop or a fault that ends an autostarted run; the exit status."""
        loop = self.loop
        signal.signal(signal.SIGTERM, self._on_stop_signal)
        signal.signal(signal.SIGINT, self._on_stop_signal)
        signal.signal(signal.SIGHUP, self._on_hup)
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.server.start()
        self.loop_thread = threading.Thread(target=self._loop_main, name="elsd-loop")
        self.loop_thread.start()
        # mlockall of a process with numba and rerun loaded takes seconds (measured ~7 s here)
        while not self.loop_ready.wait(MAIN_TICK_S) and self.loop_thread.is_alive():
            pass
        for warning in self.rt_warnings:
            self.log(f"real-time: {warning}")
        self.log(f"loop running; control socket {self.socket_path}")
        if self.options.autostart:
            reply = self.start(self.options.profile, self.options.duration_s)
            if not reply["ok"]:
                self.log(f"autostart failed: {reply['error']}")
                self._request_shutdown()
        try:
            checkpoint = time.monotonic() + SUMMARY_CHECKPOINT_S
            while self.loop_thread.is_alive():
                self.loop_thread.join(MAIN_TICK_S)
                self._drain_events()
                self._check_recorders()
                if time.monotonic() >= checkpoint:
                    self.write_summary(final=False)
                    checkpoint = time.monotonic() + SUMMARY_CHECKPOINT_S
                if self._reload_requested:
                    self._reload_requested = False
                    self.reload()
        finally:
            if self.loop_thread.is_alive():      # this thread failed: stop the loop in order
                loop.commands.append(Request("shutdown"))
                self.loop_thread.join(self.config.supervisor.ramp_down_s + SHUTDOWN_MARGIN_S)
            # the loop thread has left the drive disabled (its own finally) or never enabled it
            self._drain_events()
            self._close_recorders()
            self.write_summary(final=True)
            self.log(f"stopped in state {loop.state.name}; summary {self.paths['summary']}")
        if loop.state is State.FAULT or self.loop_error:
            return EXIT_FAULT
        incomplete = self.records_incomplete()
        if incomplete:
            self.log(f"exit status {EXIT_RECORDS_INCOMPLETE}: records incomplete: "
                     + ", ".join(f"{WRITER_NAMES[k]} {self.recorder.writers[k].file.name}" for k in incomplete))
            return EXIT_RECORDS_INCOMPLETE
        return EXIT_OK

    def _loop_main(self) -> None:
        c = self.config
        self.rt_warnings = prepare_realtime(c.realtime.priority, c.realtime.cpu, c.realtime.lock_memory)
        if self.cpu_latency.warning:
            self.rt_warnings.append(self.cpu_latency.warning)
        clock = PeriodicClock(c.period_s * c.realtime.time_scale, c.realtime.spin_s)
        try:
            with gc_suspended():
                self.loop_ready.set()
                self.loop.run_forever(clock)
        except BaseException as exc:      # the loop has faulted and disabled the drive
            self.loop_error = exc

    def _on_stop_signal(self, signum, frame) -> None:
        self._request_shutdown()

    def _request_shutdown(self) -> None:
        """The loop ramps down, disables the drive and ends; then serve() writes the summary.
        (Python runs signal handlers in the main thread between bytecodes: a deque append is
        safe there.)"""
        self.loop.commands.append(Request("shutdown"))

    def _on_hup(self, signum, frame) -> None:
        self._reload_requested = True

    def _drain_events(self) -> None:
        events = self.loop.events
        while events:
            kind, t_s, payload = events.popleft()
            at = self.wall_start + t_s
            if kind == "transition":
                self.log(f"cycle {payload.cycle}: {payload.source.name} -> {payload.target.name}: "
                         f"{self._describe(payload)}", at)
                if self.recorder:
                    self.recorder.post_event(
                        f"{payload.source.name} -> {payload.target.name}: {self._describe(payload)}",
                        "WARN" if payload.target is State.FAULT else "INFO",
                        cycle=payload.cycle, t_s=payload.t_s)
            elif kind == "drive_disabled":
                self.log(f"cycle {payload}: drive disabled", at)
            elif kind == "reload":
                self.log(f"cycle {payload[0]}: gains reloaded from {payload[1]} (bumpless)", at)
            elif kind == "exception":
                self.log(f"exception in the control loop: {type(payload).__name__}: {payload}", at)
            elif kind == "run_end":
                self.log(f"run {payload.profile.name} ended: {payload.outcome}, "
                         f"IAE {payload.iae:.6g} N*m*s, max |e| {payload.max_abs_error:.6g} N*m", at)
                self.write_summary(final=False)
                gc.collect()              # the loop is idle: cheap moment for a collection
                if self.options.autostart:
                    self._request_shutdown()

    def _describe(self, t) -> str:
        if t.detail and isinstance(t.detail, dict) and "drive_faults" in t.detail:
            d = dict(t.detail)
            d["drive_faults"] = drive_fault_names(d["drive_faults"])
            return f"{t.reason}: {format_detail(d)}"
        return t.describe()

    def log(self, text: str, wall_s: float | None = None) -> None:
        """One line in elsd.log (and on stderr), stamped with when it happened: a loop event
        is written up to MAIN_TICK_S later, so lines of the loop and of this thread may
        interleave out of order; the stamps are right."""
        line = f"{utc_text(time.time() if wall_s is None else wall_s)} {text}"
        if self._log:
            self._log.write(line + "\n")
        print(f"elsd: {text}", file=sys.stderr, flush=True)

    # --- operator requests (control-socket thread, main thread) ----------------------------

    def handle(self, request: dict) -> dict:
        cmd = request["cmd"]
        if cmd == "status":
            return self.status()
        if cmd == "start":
            return self.start(request.get("profile") or self.options.profile, request.get("duration_s"))
        if cmd == "reload":
            return self.reload()
        return self._submit(Request(cmd))

    def start(self, profile: str, duration_s) -> dict:
        if duration_s is not None and (isinstance(duration_s, bool) or not isinstance(duration_s, (int, float))
                                       or not duration_s > 0):
            return {"ok": False, "error": f"duration_s must be a number > 0, got {duration_s!r}"}
        try:
            run = build_run(self.config, profile, duration_s)
        except ConfigError as exc:
            return {"ok": False, "error": str(exc)}
        return self._submit(Request("start", run))

    def reload(self) -> dict:
        c = self.config
        old = self.loop.gain_file_path
        try:
            prepared = gain_reload.prepare(c.gain_file_path, c.controller, c.params.loading_model(),
                                           c.limits.command_max_v, c.period_s,
                                           lambda gain_file: control_options(c, gain_file),
                                           actuator_model(c.params))
        except ConfigError as exc:
            self.log(f"reload refused, keeping the gains of {old}: {exc}")
            return {"ok": False, "error": str(exc), "gain_file": str(old)}
        reply = self._submit(Request("reload", prepared))
        if reply["ok"]:
            self.log(f"reload of {prepared.path} accepted: {prepared.gain_file.gains}")
        return reply

    def _submit(self, request: Request) -> dict:
        if not self.loop_thread or not self.loop_thread.is_alive():
            return {"ok": False, "error": "the control loop is not running"}
        self.loop.commands.append(request)
        deadline = time.monotonic() + REQUEST_TIMEOUT_S
        while request.reply is None:
            if time.monotonic() > deadline:
                return {"ok": False, "error": f"the loop did not answer within {REQUEST_TIMEOUT_S} s"}
            time.sleep(0.001)
        return request.reply

    def status(self) -> dict:
        loop = self.loop
        run = loop.run
        return {
            "ok": True,
            "state": loop.state.name,
            "cycle": loop.cycle,
            "fault": loop.fault.text if loop.fault else None,
            "controller": self.config.controller,
            "gain_file": str(loop.gain_file_path),
            "period_s": self.config.period_s,
            "run": None if run is None else {
                "profile": run.profile.name, "samples": run.samples,
                "of": run.profile.samples, "iae": run.iae, "max_abs_error_nm": run.max_abs_error},
            "runs_finished": sum(1 for r in loop.runs if r.outcome),
            "frames": loop.drive.frame_counts(),
        }

    # --- summary.json ----------------------------------------------------------------------

    def write_summary(self, final: bool) -> None:
        loop = self.loop
        doc = {
            "schema": SUMMARY_SCHEMA,
            "started_utc": self.started_utc,
            "written_utc": utc_text(time.time()),
            "final": final,
            "state": loop.state.name,
            "fault": None if loop.fault is None else {
                "kind": loop.fault.name, "reason": next(
                    (self._describe(t) for t in reversed(loop.transitions) if t.target is State.FAULT), None)},
            "loop_error": None if self.loop_error is None else repr(self.loop_error),
            "config": str(self.config.source),
            "controller": self.config.controller,
            "gain_file": str(self.config.gain_file_path),
            "period_s": self.config.period_s,
            "bus": {"interface": self.config.bus.interface, "channel": self.config.bus.channel,
                    "bitrate": self.config.bus.bitrate},
            "realtime": {"priority": self.config.realtime.priority, "cpu": self.config.realtime.cpu,
                         "lock_memory": self.config.realtime.lock_memory,
                         "spin_s": self.config.realtime.spin_s,
                         "answer_wait": self.config.realtime.answer_wait,
                         "time_scale": self.config.realtime.time_scale,
                         "cpu_latency_us": self.config.realtime.cpu_latency_us
                         if self.cpu_latency and self.cpu_latency.held else None,
                         "warnings": self.rt_warnings},
            "runs": [run_summary(r, self.config.period_s) for r in loop.runs],
            "frames": loop.drive.frame_counts(),
            "transitions": [t.as_dict(self.wall_start) | {"reason": self._describe(t)}
                            for t in loop.transitions],
            "recordings": None if not self.recorder else
            {"complete": self.recorder.complete, "telemetry_optional": self.config.telemetry.optional}
            | self.recorder.stats(),
            # the files that exist and are complete (or being written, while "final" is false)
            "files": {name: str(path) for name, path in self.paths.items()
                      if name in ("summary", "log")
                      or (self.recorder and RECORDS.get(name) in self.recorder.complete_files())},
        }
        try:
            write_json_atomic(self.paths["summary"], doc)
        except OSError as exc:
            self.log(f"cannot write {self.paths['summary']}: {exc}")


def run_summary(run: RunRecord, period_s: float) -> dict:
    stats = run.stats.summary()
    answers = run.answer_stats.summary()
    return {
        "profile": run.profile.name,
        "outcome": run.outcome or "running",
        "samples": run.samples,
        "profile_samples": run.profile.samples,
        "duration_s": run.samples * period_s,
        "armed_cycle": run.armed_cycle,
        "start_cycle": run.start_cycle,
        "end_cycle": run.end_cycle,
        "iae_nm_s": run.iae,
        "max_abs_error_nm": run.max_abs_error,
        "initial_abs_error_nm": run.initial_abs_error,
        # from STEADY_FROM_S on: comparable between the runs of one daemon (loop.py says why)
        "steady": None if run.samples * period_s <= STEADY_FROM_S else {
            "from_s": STEADY_FROM_S, "iae_nm_s": run.steady_iae,
            "max_abs_error_nm": run.steady_max_abs_error},
        "gain_files": run.gain_files,
        "reloads": run.reloads,
        "loop": {
            "cycles": stats["count"],
            "deadline_misses": run.overruns + stats["skipped"],
            "overruns": run.overruns,
            "skipped": stats["skipped"],
            "jitter_us": stats["late_us"],
            "compute_us": stats["compute_us"],
            "answer_latency_us": answers["late_us"],
            "answers_missing": run.answers_missing,
        },
    }


class BusUnavailable(RuntimeError):
    pass


RECORDER_READY_S = 120.0   # the loop starts once the recorders have their files open (or died):
                           # seconds on the host, up to a minute to import rerun in the TCG guest
RING_S = 2.0               # the shared rings hold this long of rows and frames (the recorders
                           # drain them every 50 ms and 10 ms)
MIN_FRAME_BITS = 50        # shortest classic frame: 47 bits with no data and no stuffing, + 3 IFS


RECORDS = {"rrd": "telemetry", "can_log": "can_log"}    # run file -> its recorder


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
    try:
        service.open()
    except BusUnavailable as exc:
        service.log(str(exc))
        service.close()
        if created is not None:       # a refused run leaves no folder behind (the reason: stderr)
            shutil.rmtree(created)
        return 1
    try:
        return service.serve()
    finally:
        service.close()

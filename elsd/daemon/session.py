"""The daemon's session: its threads and signals, and the operator's requests.

The loop thread runs the ControlLoop (real-time: elsd/daemon/service.py says what each thread
may cost it); the main thread waits on it, drains its events into the text log (and the
telemetry's), checks the recorder children, rewrites summary.json every SUMMARY_CHECKPOINT_S
and serves SIGHUP's reload; the control socket's threads (one per client) hand requests to the
loop through its queues (an estop through its own, served first) and wait for the reply.

Signals: SIGTERM, SIGINT -> orderly stop, as the operator's `stop` (ramp to zero, disable, the
recorders closed, the final summary; exit 0 with complete records, docs/operations.md). They are
caught from the start of `elsd run`: one that arrives while the daemon opens the bus and the
recorders stops it as soon as the loop runs, before any autostart. The recorder children are in
sessions of their own (elsd/daemon/recorder.py), so Ctrl-C reaches the daemon alone.
SIGHUP -> reload the gain file (validated completely first, same controller type only).
"""
from __future__ import annotations

import gc
import math
import signal
import sys
import threading
import time

from elsd.control import actuator_model, drive_model
from elsd.daemon import profile as run_profile
from elsd.daemon import reload as gain_reload
from elsd.daemon.config import control_options
from elsd.daemon.drive import SUSPECT_LOG_MAX
from elsd.daemon.loop import Request
from elsd.daemon.recorder import WRITER_NAMES
from elsd.daemon.state import State
from elsd.daemon.summary import describe, fault_reason
from elsd.rt import PeriodicClock, gc_suspended, prepare_realtime
from elsd.schema import ConfigError

MAIN_TICK_S = 0.1
SUMMARY_CHECKPOINT_S = 0.25  # summary.json is rewritten this often (atomically), so a daemon
                             # killed outright still leaves the record of the run so far
SWITCH_INTERVAL_S = 50e-6
REQUEST_TIMEOUT_S = 2.0    # a request without a deadline of its own gets this one
REQUEST_DEADLINE_MAX_S = 60.0    # ... and none waits longer than this for the loop
REPLY_POLL_S = 0.001       # how often a control-socket thread looks for the loop's reply
SHUTDOWN_MARGIN_S = 2.0
EXIT_OK, EXIT_FAULT, EXIT_RECORDS_INCOMPLETE = 0, 1, 3    # 2: a configuration error (cli.main)


class Session:
    """One `elsd run` from the loop's start to the final summary, over an opened Service."""

    def __init__(self, service):
        self.service = service
        self.config = service.config
        self.options = service.options
        self.log = service.log
        self.loop_thread: threading.Thread | None = None
        self.loop_ready = threading.Event()
        self._reload_requested = False
        self.stop_signal: int | None = None     # SIGTERM or SIGINT received
        self._hub_dropped_logged = 0            # the unix hub's count of frames lost to us
        self._suspects_logged = 0               # the loop's suspect_frame events logged

    def catch_signals(self) -> None:
        """From here on SIGTERM and SIGINT stop the daemon in order (`elsd run` calls this
        before it opens anything); SIGHUP reloads the gains."""
        signal.signal(signal.SIGTERM, self._on_stop_signal)
        signal.signal(signal.SIGINT, self._on_stop_signal)
        signal.signal(signal.SIGHUP, self._on_hup)

    @property
    def loop(self):
        return self.service.loop

    @property
    def recorder(self):
        return self.service.recorder

    # --- the session -----------------------------------------------------------------------

    def serve(self) -> int:
        """Run until an orderly stop or a fault that ends an autostarted run; the exit status."""
        loop = self.loop
        self.catch_signals()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.service.server.start()
        self.loop_thread = threading.Thread(target=self._loop_main, name="elsd-loop")
        self.loop_thread.start()
        # mlockall of a process with numba and rerun loaded takes seconds (measured ~7 s here)
        while not self.loop_ready.wait(MAIN_TICK_S) and self.loop_thread.is_alive():
            pass
        for warning in self.service.rt_warnings:
            self.log(f"real-time: {warning}")
        self.log(f"loop running; control socket {self.service.socket_path}")
        if self.stop_signal is not None:
            self.log(f"{signal.Signals(self.stop_signal).name} during start-up: stopping")
            self._request_shutdown()
        elif self.options.autostart:
            reply = self.start(self.options.profile, self.options.duration_s)
            if not reply["ok"]:
                self.log(f"autostart failed: {reply['error']}")
                self._request_shutdown()
        try:
            checkpoint = time.monotonic() + SUMMARY_CHECKPOINT_S
            while self.loop_thread.is_alive():
                self.loop_thread.join(MAIN_TICK_S)
                self._drain_events()
                self.service.check_recorders()
                self._check_hub_drops()
                if time.monotonic() >= checkpoint:
                    self.service.write_summary(final=False)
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
            self.service.close_recorders()
            self.service.write_summary(final=True)
            self.log(f"stopped in state {loop.state.name}; summary {self.service.paths['summary']}")
        if loop.state is State.FAULT or self.service.loop_error:
            return EXIT_FAULT
        incomplete = self.service.records_incomplete()
        if incomplete:
            self.log(f"exit status {EXIT_RECORDS_INCOMPLETE}: records incomplete: "
                     + ", ".join(f"{WRITER_NAMES[k]} {self.recorder.writers[k].file.name}" for k in incomplete))
            return EXIT_RECORDS_INCOMPLETE
        return EXIT_OK

    def _check_hub_drops(self) -> None:
        """A unix bus's hub says how many frames it could not queue to this daemon (its queue
        full: the daemon did not read in time); logged when the count grows."""
        dropped = getattr(self.service.bus, "hub_dropped", 0)
        if dropped > self._hub_dropped_logged:
            self.log(f"the bus hub dropped {dropped - self._hub_dropped_logged} frame(s) to this "
                     f"daemon, {dropped} in all: its queue at the hub was full (the daemon did not "
                     f"read in time); counted in summary.json bus.hub_dropped_frames")
            self._hub_dropped_logged = dropped

    def _loop_main(self) -> None:
        c = self.config
        self.service.rt_warnings = prepare_realtime(c.realtime.priority, c.realtime.cpu, c.realtime.lock_memory)
        if self.service.cpu_latency.warning:
            self.service.rt_warnings.append(self.service.cpu_latency.warning)
        clock = PeriodicClock(c.period_s * c.realtime.time_scale, c.realtime.spin_s)
        try:
            with gc_suspended():
                self.loop_ready.set()
                self.loop.run_forever(clock)
        except BaseException as exc:      # the loop has faulted and disabled the drive
            self.service.loop_error = exc

    def _on_stop_signal(self, signum, frame) -> None:
        self.stop_signal = signum
        if self.loop is not None:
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
            at = self.service.wall_start + t_s
            if kind == "transition":
                self.log(f"cycle {payload.cycle}: {payload.source.name} -> {payload.target.name}: "
                         f"{describe(payload, self.loop)}", at)
                if self.recorder:
                    self.recorder.post_event(
                        f"{payload.source.name} -> {payload.target.name}: {describe(payload, self.loop)}",
                        "WARN" if payload.target is State.FAULT else "INFO",
                        cycle=payload.cycle, t_s=payload.t_s)
            elif kind == "drive_disabled":
                self.log(f"cycle {payload}: drive disabled", at)
            elif kind == "reload":
                self.log(f"cycle {payload[0]}: gains reloaded from {payload[1]} (bumpless)", at)
            elif kind == "suspect_frame":     # the first SUSPECT_LOG_MAX of the daemon's life
                cycle, name, what, data = payload
                self.log(f"cycle {cycle}: suspect frame {name} ({what}): {data.hex()}"
                         + (f"; later ones are counted, not logged (summary.json frames.suspect)"
                            if self._suspects_logged == SUSPECT_LOG_MAX - 1 else ""), at)
                self._suspects_logged += 1
            elif kind == "exception":
                self.log(f"exception in the control loop: {type(payload).__name__}: {payload}", at)
            elif kind == "run_end":
                self.log(f"run {payload.profile.name} ended: {payload.outcome}, "
                         f"IAE {payload.iae:.6g} N*m*s, max |e| {payload.max_abs_error:.6g} N*m", at)
                self.service.write_summary(final=False)
                gc.collect()              # the loop is idle: cheap moment for a collection
                if self.options.autostart:
                    self._request_shutdown()

    # --- operator requests (control-socket thread, main thread) ----------------------------

    def handle(self, request: dict) -> dict:
        """One request of the control socket (a thread per client): answered once its effect
        is decided. An estop goes to the loop's e-stop queue, served ahead of everything in the
        next period; the others carry a deadline (the client's, at most REQUEST_DEADLINE_MAX_S
        away, or REQUEST_TIMEOUT_S from now; a start's from the end of its build: `start`):
        one the loop has not taken by then is withdrawn and answered "not run"."""
        cmd = request["cmd"]
        if cmd == "status":
            return self.status()
        if cmd == "estop":
            read_at = self.loop.cycle
            reply = self._submit(Request("estop"), self.loop.estops)
            return {**reply, "read_at_cycle": read_at}
        given = request.get("deadline")
        if given is not None:
            if isinstance(given, bool) or not isinstance(given, (int, float)) or not math.isfinite(given):
                return {"ok": False, "error": f"deadline must be a number (CLOCK_MONOTONIC s), got {given!r}"}
            given = min(given, time.monotonic() + REQUEST_DEADLINE_MAX_S)
            if time.monotonic() > given:
                return {"ok": False, "error": f"{cmd} not run: its deadline had passed when it was read"}
        if cmd == "start":
            return self.start(request.get("profile") or self.options.profile, request.get("duration_s"),
                              given, timeout_s=REQUEST_TIMEOUT_S)
        deadline = time.monotonic() + REQUEST_TIMEOUT_S if given is None else given
        if cmd == "reload":
            return self.reload(deadline)
        return self._submit(Request(cmd), self.loop.commands, deadline)

    def start(self, profile: str, duration_s, deadline: float | None = None,
              timeout_s: float | None = None) -> dict:
        """Build the run here, in the caller's thread (a control-socket thread, the main thread
        for an autostart), and hand it to the loop. profile.build_run checks the loop's state,
        the profile and its duration before it samples anything, so a refused start costs the
        loop nothing; the samples (up to MAX_PROFILE_SAMPLES, ~10 s for an hour at 1 kHz) are
        made in blocks, the GIL released between them.

        deadline: the client's (monotonic s), kept as given: the client stops waiting then, so
        a start built past it is answered "not run" and never runs (`elsd ctl start` allows for
        the build: daemon_cli.START_BUILD_ALLOWANCE_S). timeout_s: counted from the end of the
        build, for a request without a deadline of its own. Neither: no deadline (autostart)."""
        began = time.monotonic()
        try:
            run = run_profile.build_run(self.config, profile, duration_s, self.loop.state)
        except ConfigError as exc:
            return {"ok": False, "error": str(exc)}
        built = time.monotonic()
        if timeout_s is not None and deadline is None:
            deadline = built + timeout_s
        if deadline is not None and built > deadline:
            return {"ok": False, "error": f"start not run: its deadline passed while its profile was "
                                          f"built ({run.profile.samples:,} samples in "
                                          f"{built - began:.1f} s); give the request more time"}
        return self._submit(Request("start", run), self.loop.commands, deadline)

    def reload(self, deadline: float | None = None) -> dict:
        c = self.config
        old = self.loop.gain_file_path
        try:
            # the drive's model and the loop's command limit (a CiA 402 drive's own 0x6072);
            # the file refused as at start: its period, its plant (gains.check_for_daemon)
            command = self.loop.drive.command_quantity
            model = drive_model(c.params, command)
            prepared = gain_reload.prepare(c.gain_file_path, c.controller, model.loading_model,
                                           self.loop.limits.command_max_v, c.period_s,
                                           lambda gain_file: control_options(c, gain_file),
                                           actuator_model(c.params), command=command,
                                           drive_lag_s=model.drive_lag_s,
                                           plant_digest=c.params.digest,
                                           allow_other_plant=c.allow_other_plant)
        except ConfigError as exc:
            self.log(f"reload refused, keeping the gains of {old}: {exc}")
            return {"ok": False, "error": str(exc), "gain_file": str(old)}
        reply = self._submit(Request("reload", prepared), self.loop.commands, deadline)
        if reply["ok"]:
            self.log(f"reload of {prepared.path} accepted: {prepared.gain_file.gains}")
        return reply

    def _submit(self, request: Request, queue, deadline: float | None = None) -> dict:
        """Hand `request` to the loop through `queue` and wait for its reply. At the deadline
        (monotonic s) a request still queued is withdrawn: it never runs, and the answer says
        so; one the loop has taken is answered when it has acted (the loop refuses one it took
        late: Request.deadline_ns)."""
        if not self.loop_thread or not self.loop_thread.is_alive():
            return {"ok": False, "error": "the control loop is not running"}
        if deadline is not None:
            request.deadline_ns = round(deadline * 1e9)
        queue.append(request)
        while request.reply is None:
            expired = deadline is not None and time.monotonic() > deadline
            alive = self.loop_thread.is_alive()
            if expired or not alive:
                try:
                    queue.remove(request)          # still queued: it will never run
                except ValueError:                 # the loop has taken it: its reply is coming
                    if not alive and request.reply is None:
                        return {"ok": False, "error": f"{request.kind}: the control loop ended "
                                                      f"while acting on it (the drive is disabled)"}
                else:
                    return {"ok": False, "error": f"{request.kind} not run: " + (
                        "the loop did not take it by its deadline" if expired
                        else "the control loop has ended (the drive is disabled)")}
            time.sleep(REPLY_POLL_S)
        return request.reply

    def status(self) -> dict:
        loop = self.loop
        run = loop.run
        return {
            "ok": True,
            "state": loop.state.name,
            "cycle": loop.cycle,
            "fault": loop.fault.text if loop.fault else None,
            "fault_reason": fault_reason(loop),
            "controller": self.config.controller,
            "gain_file": str(loop.gain_file_path),
            "period_s": self.config.period_s,
            "run": None if run is None else {
                "profile": run.profile.name, "samples": run.samples,
                "of": run.profile.samples, "iae": run.iae, "max_abs_error_nm": run.max_abs_error},
            "runs_finished": sum(1 for r in loop.runs if r.outcome),
            "frames": loop.drive.frame_counts(),
            "hub_dropped_frames": getattr(self.service.bus, "hub_dropped", None),
        }

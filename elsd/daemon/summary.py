"""summary.json: the daemon's record of a session, rewritten atomically while it runs and once
at the end (schema elsd-summary/1, docs/operations.md), and the text of a transition as the
summary and the text log give it."""
from __future__ import annotations

import contextlib
import json
import math
import os
import time
from pathlib import Path

from elsd.daemon.config import DaemonConfig
from elsd.daemon.loop import STEADY_FROM_S, ControlLoop, RunRecord
from elsd.daemon.state import State, Transition, format_detail, utc_text

SUMMARY_SCHEMA = "elsd-summary/1"
RECORDS = {"rrd": "telemetry", "can_log": "can_log"}    # run file -> its recorder


def write_json_atomic(path: Path, doc: dict) -> None:
    """A reader sees the old file or the new one, never half of one; fsynced before the rename.
    A write that fails (OSError: a full disk) leaves the old file as it was and no temporary
    file behind, and raises."""
    text = json.dumps(doc, indent=2, sort_keys=False, default=str) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def describe(t: Transition, loop: ControlLoop) -> str:
    """A transition's reason with its values, the drive's fault code named by its adapter."""
    if t.detail and isinstance(t.detail, dict) and "drive_faults" in t.detail:
        d = dict(t.detail)
        d["drive_faults"] = loop.drive.fault_names(d["drive_faults"])
        return f"{t.reason}: {format_detail(d)}"
    return t.describe()


def fault_reason(loop: ControlLoop) -> str | None:
    """The latched fault's reason with its values (the FAULT transition's), or None."""
    if loop.fault is None:
        return None
    return next((describe(t, loop) for t in reversed(loop.transitions) if t.target is State.FAULT), None)


def _finite(value: float) -> float | None:
    """value, or None where it is not finite (JSON has no inf)."""
    return value if math.isfinite(value) else None


class SummaryWriter:
    """Writes summary.json from the loop's records and the session's (the loop keeps running:
    it reads plain attributes and lists the loop only appends to)."""

    def __init__(self, config: DaemonConfig, paths: dict, wall_start: float, log):
        self.config = config
        self.paths = paths
        self.wall_start = wall_start
        self.started_utc = utc_text(wall_start)
        self.log = log
        self.bus = None         # the opened bus (Service.open): a unix bus counts the hub's drops

    def write(self, loop: ControlLoop, final: bool, *, loop_error: BaseException | None,
              rt_warnings: list, cpu_latency_held: bool, recorder, write_errors: list = (),
              log_complete: bool = True) -> OSError | None:
        """Write summary.json; the OSError if that failed (the previous version stands)."""
        c = self.config
        doc = {
            "schema": SUMMARY_SCHEMA,
            "started_utc": self.started_utc,
            "written_utc": utc_text(time.time()),
            "final": final,
            "state": loop.state.name,
            "fault": None if loop.fault is None else {"kind": loop.fault.name, "reason": fault_reason(loop)},
            "loop_error": None if loop_error is None else repr(loop_error),
            "config": str(c.source),
            "controller": c.controller,
            "gain_file": str(c.gain_file_path),
            "period_s": c.period_s,
            # the loading drive: its protocol and what the controller commands it
            "drive": {"protocol": c.drive.protocol, "command_quantity": loop.drive.command_quantity,
                      "command_limit": loop.limits.command_max_v,
                      # the I2t monitor: the motor's continuous torque and its time constant
                      # (None: the monitor off)
                      "motor_torque_rms_limit_nm": _finite(loop.limits.command_rms_max
                                                           * loop.limits.motor_torque_per_unit),
                      "thermal_tau_s": _finite(loop.limits.thermal_tau_s)}
            | ({"node_id": c.drive.node_id, "eds": str(c.drive.eds_path),
                "cia402": {"startup": loop.drive.startup.as_dict() if loop.drive.startup else None}}
               if c.drive.protocol == "cia402" else {}),
            "bus": {"interface": c.bus.interface, "channel": c.bus.channel, "bitrate": c.bus.bitrate,
                    # frames the unix bus's hub could not queue to the daemon (None: not that bus)
                    "hub_dropped_frames": getattr(self.bus, "hub_dropped", None)},
            "realtime": {"priority": c.realtime.priority, "cpu": c.realtime.cpu,
                         "lock_memory": c.realtime.lock_memory,
                         "spin_s": c.realtime.spin_s,
                         "answer_wait": c.realtime.answer_wait,
                         "time_scale": c.realtime.time_scale,
                         "cpu_latency_us": c.realtime.cpu_latency_us if cpu_latency_held else None,
                         "warnings": rt_warnings},
            "runs": [run_summary(r, c.period_s) for r in loop.runs],
            "frames": loop.drive.frame_counts(),
            "transitions": [t.as_dict(self.wall_start) | {"reason": describe(t, loop)}
                            for t in loop.transitions],
            "recordings": None if not recorder else
            {"complete": recorder.complete, "telemetry_optional": c.telemetry.optional}
            | recorder.stats(),
            # the files that exist and are complete (or being written, while "final" is false)
            "files": {name: str(path) for name, path in self.paths.items()
                      if name == "summary" or (name == "log" and log_complete)
                      or (recorder and RECORDS.get(name) in recorder.complete_files())},
            # the records that could not be written, first error first: {"file", "errno",
            # "error"} (a recorder's file, summary.json, elsd.log); they ended the run
            "write_errors": list(write_errors),
        }
        try:
            write_json_atomic(self.paths["summary"], doc)
        except OSError as exc:
            return exc
        return None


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
        # RUNNING from approach_cycle (the drive enabled, elsd/daemon/approach.py), sample 0 at
        # start_cycle (-1: the run ended before it)
        "approach_cycle": run.approach_cycle,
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

"""Soak: daemon + real-time plant emulator at 1 kHz on the loopback unix bus for N minutes.

    python tests/bench/bench_soak.py                       # 10 minutes
    python tests/bench/bench_soak.py --minutes 1 --keep /tmp/soak

One `elsd run --autostart` of rated-sine-1hz for the whole soak against `plant-emulator`
through the hub (started with --verbose, so it logs every client's frame counts on exit).
Printed: deadline misses, wake-up jitter, the daemon's RSS (main process and recorder child)
a few seconds after RUNNING and just before the end, and the frame books:

- daemon sent X == emulator received X, for every frame the daemon sends (nothing lost between);
- emulator answers (3 per SYNC answered) == daemon received + dropped, up to the answers to the
  last SYNC still in flight when the daemon stopped reading (<= 3);
- the CAN log's lines == frames the daemon sent + took from the bus, minus the frames the
  recorder's ring dropped;
- the hub's per-client counts: sent, delivered, dropped (a full client queue).

Host stalls: /proc/stat's steal time is sampled every 100 ms during the run; the largest steal
in one 100 ms window and the total are printed next to the deadline misses, so a miss can be
told from a host that descheduled the VM.

Watchdogs: by default the daemon's torque timeout is 1000 periods, the emulator's SYNC
watchdog 1 s and its CYCLE-gap limit 15, the most its setting allows (bench_daemon.py
--relaxed-watchdogs), so a host stall of up to 15 ms costs samples, not the soak.
--shipped-watchdogs keeps the shipped 3 periods / 10 ms / a gap of 3.
Targets: completed, RSS growth <= 5 MB, books balanced. Exit status 0 if all are met.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from elsd.daemon.control_socket import request as ctl_request
from elsd.daemon.demo import (
    LocalBench, daemon_config, python_module, split_cpus, wait_for_text, READY_TIMEOUT_S,
)

PROFILE = "rated-sine-1hz"
PERIOD_S = 1e-3
RSS_GROWTH_LIMIT_KB = 5 * 1024
IN_FLIGHT_MAX = 3            # answers to the last SYNC the daemon may not have read before exit
USER_HZ = os.sysconf("SC_CLK_TCK")
RELAXED_DRIVE = {"watchdog_timeout_s": 1.0, "heartbeat_timeout_s": 5.0, "max_cycle_gap": 15}  # as bench_daemon's


class VerboseHubBench(LocalBench):
    """LocalBench whose hub logs each client's sent/delivered/dropped counts when it leaves."""

    def start_hub(self) -> None:
        log = self.out / "hub.log"
        out = self._log("hub.log")
        self.hub = subprocess.Popen(python_module("elsd.bus.hub", "--path", self.bus["channel"], "--verbose"),
                                    stdout=out, stderr=out, stdin=subprocess.DEVNULL)
        wait_for_text(log, "ready", self.hub, READY_TIMEOUT_S)
        self._realtime(self.hub)


def steal_ticks() -> int:
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8])           # cpu user nice system idle iowait irq softirq steal


class StealSampler(threading.Thread):
    """Steal time of the whole machine in 100 ms windows."""

    def __init__(self):
        super().__init__(daemon=True)
        self.stop = threading.Event()
        self.start_ticks = steal_ticks()
        self.max_window_ticks = 0
        self.windows_with_steal = 0

    def run(self) -> None:
        last = self.start_ticks
        while not self.stop.wait(0.1):
            now = steal_ticks()
            if now - last:
                self.windows_with_steal += 1
            self.max_window_ticks = max(self.max_window_ticks, now - last)
            last = now
        self.end_ticks = steal_ticks()


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


def rss_set(pid: int, emulator_pid: int) -> dict:
    """RSS of the daemon, of its recorder child and of the emulator (kB)."""
    return {"daemon": rss_kb(pid), "recorder": sum(rss_kb(c) or 0 for c in children(pid)),
            "emulator": rss_kb(emulator_pid)}


def hub_counts(log: Path) -> list[dict]:
    pattern = re.compile(r"client (\d+) (\w[\w ]*?): sent (\d+), delivered (\d+), dropped (\d+), malformed (\d+)")
    return [{"client": int(m[1]), "sent": int(m[3]), "delivered": int(m[4]), "dropped": int(m[5]),
             "malformed": int(m[6])} for m in pattern.finditer(log.read_text(errors="replace"))]


def print_header(name: str) -> None:
    """The run's first lines: when, on what machine under what load, and the command."""
    print(f"# {name} {time.strftime('%Y-%m-%d %H:%M:%S %Z')} on {platform.node()}, "
          f"{os.cpu_count()} CPUs, Linux {platform.release()}, Python {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    print(f"# command: {' '.join([sys.executable, *sys.argv])}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--cpu", type=int, default=split_cpus()[0],
                        help="CPU for the loop thread, the hub and emulator on the others "
                             "(default: the last CPU, as elsd demo)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the run folder under DIR")
    parser.add_argument("--shipped-watchdogs", action="store_true")
    args = parser.parse_args(argv)
    seconds = args.minutes * 60.0
    print_header("bench_soak")
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix="bench-soak-", dir=args.keep))
    bus = {"interface": "unix", "channel": f"@elsd-soak-{os.getpid()}"}
    emulator = {"mode": "real-time", "period_s": PERIOD_S}
    daemon = {"period_s": PERIOD_S, "realtime": {"cpu": args.cpu, "answer_wait": "spin"}}
    nodes = set(range(os.cpu_count() or 1)) - {args.cpu} if args.cpu is not None else None
    if not args.shipped_watchdogs:
        emulator["drive"] = RELAXED_DRIVE
        daemon["supervisor"] = {"torque_timeout_periods": 1000}
    steal = StealSampler()
    segments = []
    with VerboseHubBench(out / "bench", bus, emulator, cpus=nodes or None) as bench:
        config = daemon_config(out / "elsd.yaml", bus, **daemon)
        steal.start()
        soak_end = time.monotonic() + seconds
        while time.monotonic() < soak_end - 10.0 and len(segments) < MAX_SEGMENTS:
            segments.append(run_segment(config, out / f"run{len(segments)}", soak_end - time.monotonic(),
                                        bench.emulator.pid))
        steal.stop.set()
        steal.join()
    # the bench has stopped: the emulator's summary and the hub's counts are written
    emu = json.loads(bench.emulator_summary.read_text())
    hub = hub_counts(out / "bench" / "hub.log")
    failed = []
    steal_total_s = (steal.end_ticks - steal.start_ticks) / USER_HZ
    print(f"host steal during the soak: {steal_total_s:.2f} s total, in {steal.windows_with_steal} "
          f"100 ms windows, max {steal.max_window_ticks * 1000 / USER_HZ:.0f} ms in one window")
    sent_total: dict[str, int] = {}
    taken_total = 0
    for i, seg in enumerate(segments):
        failed += [f"segment {i}: {f}" for f in report_segment(i, seg)]
        for name, n in seg["summary"]["frames"]["sent"].items():
            sent_total[name] = sent_total.get(name, 0) + n
        taken_total += seg["taken"]
    emu_rx = emu["frames"]["received_by_name"]
    emu_rss = emu.get("rss_kb") or {}
    longest = max(segments, key=lambda seg: seg["summary"]["runs"][0]["samples"])
    print(f"daemon runs: {len(segments)}; outcomes {[seg['summary']['runs'][0]['outcome'] for seg in segments].count('completed')} "
          f"completed; faults by kind "
          f"{ {k: [seg['summary']['fault']['kind'] for seg in segments if seg['summary']['fault']].count(k) for k in {seg['summary']['fault']['kind'] for seg in segments if seg['summary']['fault']}} }; "
          f"longest run {longest['summary']['runs'][0]['samples'] * PERIOD_S:.1f} s; deadline misses in all "
          f"{sum(seg['summary']['runs'][0]['loop']['deadline_misses'] for seg in segments)} of "
          f"{sum(seg['summary']['runs'][0]['loop']['cycles'] for seg in segments)} cycles")
    print(f"emulator over the whole soak: received {emu_rx}, dropped {emu['frames']['dropped_by_kind']}, "
          f"syncs answered {emu['syncs_answered']}, drive trips {emu['drive']['trips']}, "
          f"fault resets {emu['drive']['fault_resets']}; its own RSS figures (start: before the "
          f"plant's JIT compile) {emu_rss}")
    firsts = [seg["rss_start"] for seg in segments if seg["rss_start"]]
    lasts = [seg["rss_end"] for seg in segments if seg["rss_end"]]
    if firsts and lasts:
        growth = lasts[-1]["emulator"] - firsts[0]["emulator"]
        print(f"emulator RSS (from /proc, 5 s after the first RUNNING to the end): {firsts[0]['emulator']} -> "
              f"{lasts[-1]['emulator']} kB, growth {growth} kB")
        if growth > RSS_GROWTH_LIMIT_KB:
            failed.append(f"emulator RSS growth {growth} kB")
    for name, n in sent_total.items():
        if emu_rx.get(name, 0) != n:
            failed.append(f"daemon sent {n} {name}, emulator received {emu_rx.get(name, 0)}")
    answers = 3 * emu["syncs_answered"]
    slack = IN_FLIGHT_MAX * len(segments)
    print(f"books: daemon sent {sent_total} == emulator received; emulator answers {answers}, "
          f"taken by the daemons {taken_total} (difference {answers - taken_total}, allowed 0..{slack})")
    if not 0 <= answers - taken_total <= slack:
        failed.append(f"answers {answers} vs taken {taken_total}")
    print(f"hub clients: {hub}")
    if not hub or any(c["dropped"] or c["malformed"] for c in hub):
        failed.append(f"hub drops {hub}")
    if len(segments) != 1:
        failed.append(f"{len(segments)} daemon runs: the first did not last the soak")
    print(f"run folder: {out}")
    print("targets: " + ("met" if not failed else "NOT met: " + "; ".join(failed)))
    return 1 if failed else 0


MAX_SEGMENTS = 1000


def run_segment(config: Path, run_dir: Path, seconds: float, emulator_pid: int) -> dict:
    """One `elsd run --autostart` of `seconds`; RSS sampled after RUNNING and near the end."""
    log = open(run_dir.with_suffix(".log"), "wb")
    started = time.monotonic()
    proc = subprocess.Popen(python_module("elsd.cli", "run", "--config", str(config), "--duration",
                                          repr(round(seconds, 3)), "--out", str(run_dir), "--autostart"),
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    sock = run_dir / "elsd.sock"
    running_at = None
    while proc.poll() is None and running_at is None:
        try:
            if sock.exists() and ctl_request(sock, {"cmd": "status"}, timeout_s=2.0)["state"] == "RUNNING":
                running_at = time.monotonic()
        except (OSError, KeyError):
            pass
        time.sleep(0.05)
    rss_start = rss_end = None
    if running_at is not None:
        end_at = running_at + seconds - 2.0
        time.sleep(min(1.0, max(0.0, end_at - time.monotonic())))  # past the first allocations
        if proc.poll() is None:
            rss_start = rss_set(proc.pid, emulator_pid)
        while proc.poll() is None and time.monotonic() < end_at:
            time.sleep(min(2.0, max(0.0, end_at - time.monotonic())))
            if proc.poll() is None:
                rss_end = rss_set(proc.pid, emulator_pid)
    status = proc.wait(seconds + 120.0)
    log.close()
    summary = json.loads((run_dir / "summary.json").read_text())
    frames = summary["frames"]
    return {"status": status, "wall_s": time.monotonic() - started, "summary": summary,
            "rss_start": rss_start, "rss_end": rss_end, "run_dir": run_dir,
            "taken": sum(frames["received"].values()) + frames["dropped_total"]}


def report_segment(i: int, seg: dict) -> list[str]:
    summary, failed = seg["summary"], []
    run = summary["runs"][0]
    loop = run["loop"]
    j, c = loop["jitter_us"], loop["compute_us"]
    print(f"segment {i}: {run['outcome']} after {run['samples']} samples ({run['samples'] * PERIOD_S:.1f} s "
          f"of {run['profile_samples'] * PERIOD_S:.1f} s), exit status {seg['status']}, fault {summary['fault']}")
    print(f"  loop: {loop['cycles']} cycles, deadline misses {loop['deadline_misses']} "
          f"(overruns {loop['overruns']}, skipped {loop['skipped']}), answers missing {loop['answers_missing']}")
    print(f"  wake-up jitter us: p50 {j['p50']:.1f} p99 {j['p99']:.1f} p99.9 {j['p99.9']:.1f} max {j['max']:.1f}; "
          f"compute us: p50 {c['p50']:.1f} p99 {c['p99']:.1f} max {c['max']:.1f}")
    print(f"  IAE {run['iae_nm_s']:.5g} N*m*s, max |e| {run['max_abs_error_nm']:.4g} N*m")
    if run["outcome"] != "completed":
        failed.append(f"run {run['outcome']}")
    # a process that had already exited at a sample reads None: no growth figure from that run
    if seg["rss_start"] and seg["rss_end"] and None not in (
            *(seg["rss_start"][k] for k in ("daemon", "recorder")),
            *(seg["rss_end"][k] for k in ("daemon", "recorder"))):
        growth = {k: seg["rss_end"][k] - seg["rss_start"][k] for k in ("daemon", "recorder")}
        print(f"  RSS kB: start {seg['rss_start']}, end {seg['rss_end']}, growth {growth}")
        if max(growth.values()) > RSS_GROWTH_LIMIT_KB:
            failed.append(f"RSS growth {growth} kB > {RSS_GROWTH_LIMIT_KB}")
    else:
        print("  RSS: not sampled twice (the run ended within seconds)")
    frames = summary["frames"]
    print(f"  sent {frames['sent']}, send failures {frames['send_failures']}; received {frames['received']}, "
          f"dropped {frames['dropped_total']}, skipped counters {frames['skipped_counter']}")
    lines = sum(1 for _ in open(seg["run_dir"] / "can.log", "rb"))
    rec = (summary["recordings"] or {}).get("can_log") or {}
    expected = sum(frames["sent"].values()) + seg["taken"] - (rec.get("frames_dropped") or 0)
    print(f"  CAN log {lines} lines == sent + taken - ring drops = {expected}: {lines == expected}")
    if lines != expected:
        failed.append(f"CAN log {lines} lines != {expected}")
    return failed


if __name__ == "__main__":
    raise SystemExit(main())

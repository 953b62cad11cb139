"""Gain margin on K1 = K_s K_d / (N J_d), the loop gain from U_d to the torque's acceleration.

The plant's K_d (a torque drive's: its torque gain k_T, K1 = K_s k_T / (N J_d)) is scaled by g while the controller keeps its nominal model (as a plant that is
really stronger than identified would do to it), and g is bisected to the edge of stability on
a given scenario. The loop is nonlinear (saturation, friction, the STSMC's sqrt), so stability
is judged on the trajectory the scenario drives, and the loop is unstable at g when either:
- it diverges (|T| > 1e6 N.m or not finite);
- it does not forget a kick: a one-sample pulse of PULSE_NM on the measured torque at
  PULSE_AT of the run leaves a difference max |T_pulsed - T| over the run's last WINDOW of at
  least DECAY of its value over the WINDOW after the pulse (a growing or undamped oscillation:
  what the Ziegler-Nichols ultimate gain marks on the linear loop);
- it oscillates on its own: the RMS of the torque error above OSC_HZ over the run's second half
  exceeds OSC_FRACTION of the rated torque (the saturating limit cycles a too-strong plant puts
  the loop in are discrete-time orbits that lock to the sample grid and forget a kick).
OSC_HZ sits above the forced response's harmonics of a 1 Hz scenario (0.04-0.7 N.m on the
shipped gains) and below the limit cycles (70-90 Hz, 9-500 N.m): scan on rated-sine-1hz.
Protections are off during the scan: it measures the loop, not the bench's trips.

The margin of a gain file is the minimum over every rated scenario (RATED_SCENARIOS, each run
for at least MIN_DURATION_S; `min_margin`): issue 19 found the 4 s 1 Hz run's margin 2.02 for a
PID that goes unstable at K1 x 1.94 on the rated 5 and 10 Hz sines. The minimum is found without
bisecting every scenario: once one scenario's edge is bracketed, the next is tested once at the
bracket's stable end, and bisected (below it) only when it is unstable there.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

import numba
from numba import njit, prange

from elsd.sim.corners import moved
from elsd.sim.engine import (METRICS, TRACE_ROWS, TR_ERR, TR_TORQUE, TRIP_NONE, Batch, SimSetup, _closed_loop,
                             check_signals, simulate_fast)
from elsd.scenario import SIG_NOISE, get_scenario, on_bench
from plant_emulator.params import DRIVE_GAIN_FIELD

PULSE_NM = 10.0         # 10 % of the rated torque, one sample: well above the STSMC's chatter
PULSE_AT = 0.4          # fraction of the run where the pulse comes
WINDOW = 0.1            # fraction of the run each pulse window spans
DECAY = 0.5             # stable: the pulse's effect at the end is below half its first swing
OSC_HZ = 30.0           # the error above this is oscillation, not tracking of the scenario
OSC_FRACTION = 0.05     # ... and more than 5 % of T_rated RMS of it is a sustained oscillation


def high_passed_rms(x: np.ndarray, dt: float, f_hz: float) -> float:
    """RMS of x's content above f_hz (FFT, bins below zeroed)."""
    spectrum = np.fft.rfft(x - np.mean(x))
    spectrum[np.fft.rfftfreq(x.size, dt) < f_hz] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spectrum, x.size) ** 2)))


def margin_setup(setup: SimSetup, g: float) -> SimSetup:
    """The setup `instability` runs at K1 x g: the plant's drive gain x g, protections off."""
    # a motor g x stronger per volt is g x stronger at its current limit too (elsd.sim.corners
    # moved: the voltage drive's T_m_max x g, its command limit T_m_max / K_d = 17.5 V held; a
    # torque drive's torque gain scales the torque at its clamped target by itself)
    return replace(setup.on(moved(setup.params, {DRIVE_GAIN_FIELD[setup.command]: g})), protect=False)


def kicked(sig: np.ndarray) -> np.ndarray:
    """The margin run's signals with the one-sample pulse of PULSE_NM at PULSE_AT of the run."""
    out = sig.copy()
    out[SIG_NOISE, int(PULSE_AT * sig.shape[1])] += PULSE_NM
    return out


def _oscillation(s: SimSetup, error: np.ndarray) -> str | None:
    n = error.size
    osc = high_passed_rms(error[n // 2:], s.dt, OSC_HZ)
    if osc > OSC_FRACTION * s.controller_model.T_rated:
        return f"oscillation: {osc:.3g} N.m rms above {OSC_HZ:g} Hz"
    return None


def _undamped(base_torque: np.ndarray, pulsed_torque: np.ndarray) -> str | None:
    n = base_torque.size
    k0, w = int(PULSE_AT * n), max(1, int(WINDOW * n))
    d = np.abs(pulsed_torque - base_torque)
    first, last = float(np.max(d[k0:k0 + w])), float(np.max(d[n - w:]))
    if not last < DECAY * first:
        return f"undamped: a kick's effect {last:.3g} N.m at the end, {first:.3g} N.m after it"
    return None


def instability(setup: SimSetup, controller: str, gains, g: float) -> str | None:
    """Why the loop is unstable with the plant's drive gain (K_d or torque_gain) x g (None: it is stable)."""
    s = margin_setup(setup, g)
    sig = s.signals()
    base = simulate_fast(s, controller, gains, sig=sig)
    if base.tripped:
        return "diverged"
    why = _oscillation(s, base.error)
    if why is not None:
        return why
    pulsed = simulate_fast(s, controller, gains, sig=kicked(sig))
    if pulsed.tripped:
        return "diverged"
    return _undamped(base.torque, pulsed.torque)


@njit(parallel=True, cache=True)
def _jobs(kind, coefs, ps, flags, lims, sigs, which, lengths, dt, n_sub, metric, delay, resolutions, steps,
          traces):
    """Run j: the closed loop of coefs[j] on plant ps[j] with signals sigs[which[j], :, :lengths[j]]
    (the engine's own _closed_loop); its traces in traces[j] where traces has columns."""
    n = coefs.shape[0]
    costs = np.empty(n)
    trips = np.empty(n, dtype=np.int64)
    samples = np.empty(n, dtype=np.int64)
    for j in prange(n):
        costs[j], trips[j], samples[j] = _closed_loop(
            kind, coefs[j], ps[j], flags[j], lims[j], sigs[which[j], :, :lengths[j]], dt, n_sub, metric, delay,
            resolutions[j], steps, traces[j, :, :lengths[j]])
    return costs, trips, samples


def run_jobs(runs, controller: str, metric: str = "iae", record: bool = False):
    """Several runs of one controller at once, on the engine's kernel in parallel over the runs
    (not only over the gain vectors of one setup, as simulate_batch): runs is a sequence of
    (setup, gains vector, signals); the setups share the period, substeps, delay and bus.
    Returns (Batch, traces): each run's cost, trip and trip sample exactly as simulate_batch
    gives them, and with record its traces (runs x TRACE_ROWS x samples, as simulate_fast's
    up to each run's length; None without record)."""
    runs = list(runs)
    if not runs:
        empty = np.zeros(0)
        return Batch(empty, empty.astype(np.int64), empty.astype(np.int64)), None
    first = runs[0][0]
    key = (first.dt, first.n_sub, first.delay_periods, first.bus)
    if any((s.dt, s.n_sub, s.delay_periods, s.bus) != key for s, _, _ in runs):
        raise ValueError("run_jobs: the runs must share the period, substeps, delay and bus")
    sig_index: dict[int, int] = {}
    sig_list = []
    for _, _, sig in runs:
        if id(sig) not in sig_index:
            sig_index[id(sig)] = len(sig_list)
            sig_list.append(check_signals(sig))
    width = max(sig.shape[1] for sig in sig_list)
    sigs = np.zeros((len(sig_list), sig_list[0].shape[0], width))
    for i, sig in enumerate(sig_list):
        sigs[i, :, :sig.shape[1]] = sig
    which = np.array([sig_index[id(sig)] for _, _, sig in runs], dtype=np.int64)
    lengths = np.array([sig.shape[1] for _, _, sig in runs], dtype=np.int64)
    kinds = {s.kind(controller) for s, _, _ in runs}
    if len(kinds) != 1:
        raise ValueError("run_jobs: the runs must be of one kind (all closed loop)")
    coefs = np.stack([s.coefficients(controller, g) for s, g, _ in runs])
    ps = np.stack([s.params.vector() for s, _, _ in runs])
    flags = np.array([s.flags for s, _, _ in runs], dtype=np.int64)
    lims = np.stack([s.limits() for s, _, _ in runs])
    resolutions = np.array([s.scenario.torque_resolution_nm for s, _, _ in runs], dtype=np.float64)
    traces = np.zeros((len(runs), TRACE_ROWS, width if record else 0))
    # one run at a time to each thread as it frees (the runs' lengths differ: a trip ends one)
    chunk = numba.get_parallel_chunksize()
    numba.set_parallel_chunksize(1)
    try:
        out = _jobs(kinds.pop(), coefs, ps, flags, lims, sigs, which, lengths, first.dt, first.n_sub,
                    METRICS[metric], first.delay_periods, resolutions, first.steps(), traces)
    finally:
        numba.set_parallel_chunksize(chunk)
    return Batch(*out), (traces if record else None)


def stable_pack(setups, controller: str, pack, g: float, wave: int = 8) -> np.ndarray:
    """True per gain vector of pack (rows) where `instability` finds the loop stable at K1 x g
    on every setup of `setups`: the same runs and the same criteria, the base and the pulsed
    run of each vector made together and several vectors (and, when few are left, several
    setups) at once on run_jobs. A vector's tests stop at its first unstable setup, except
    that the runs of one wave are made together (`wave`: the runs a wave aims at)."""
    pack = np.atleast_2d(np.asarray(pack, dtype=np.float64))
    ok = np.ones(len(pack), dtype=bool)
    prepared = []
    for setup in setups:
        s = margin_setup(setup, g)
        sig = s.signals()
        prepared.append((s, sig, kicked(sig)))
    pos = 0
    while pos < len(prepared):
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            break
        count = max(1, min(len(prepared) - pos, -(-wave // (2 * idx.size))))
        block = prepared[pos:pos + count]
        runs = [(s, pack[a], sig) for s, base, pulsed in block for a in idx for sig in (base, pulsed)]
        batch, traces = run_jobs(runs, controller, record=True)
        for b, (s, base, _) in enumerate(block):
            n = base.shape[1]
            for i, a in enumerate(idx):
                j = 2 * (b * idx.size + i)
                if not ok[a]:
                    continue
                if batch.trips[j] != TRIP_NONE:
                    ok[a] = False           # "diverged"
                elif _oscillation(s, traces[j, TR_ERR, :n]) is not None:
                    ok[a] = False
                elif batch.trips[j + 1] != TRIP_NONE:
                    ok[a] = False           # "diverged"
                elif _undamped(traces[j, TR_TORQUE, :n], traces[j + 1, TR_TORQUE, :n]) is not None:
                    ok[a] = False
        pos += count
    return ok


def _bracket(stable, g_max: float, rel_tol: float, below: float | None = None) -> tuple[float, float]:
    """(lo, hi): stable at lo, unstable at hi, hi / lo <= 1 + rel_tol; (g_max, inf) if stable up
    to g_max, (0, 1 / g_max) if unstable down to it. below: a factor known unstable (the edge is
    searched under it)."""
    if below is None and stable(1.0):
        lo, hi = 1.0, 2.0
        while stable(hi):
            lo, hi = hi, 2.0 * hi
            if lo >= g_max:
                return g_max, math.inf
    else:
        hi = 1.0 if below is None else below
        lo = 0.5 * hi if below is None or below <= 1.0 else 1.0
        while not stable(lo):
            lo, hi = 0.5 * lo, lo
            if hi <= 1.0 / g_max:
                return 0.0, hi
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi


def _edge(lo: float, hi: float) -> float:
    return math.inf if math.isinf(hi) else 0.0 if lo == 0.0 else math.sqrt(lo * hi)


def gain_margin(setup: SimSetup, controller: str, gains, g_max: float = 64.0,
                rel_tol: float = 0.01) -> float:
    """The factor on K1 at the edge of stability (geometric bisection to rel_tol): stable at
    g = 1 up to it. inf if still stable at g_max, 0 if unstable down to 1/g_max."""
    def stable(g: float) -> bool:
        return instability(setup, controller, gains, g) is None

    return _edge(*_bracket(stable, g_max, rel_tol))


# Every rated scenario (elsd/scenario.py): the margin is their minimum
RATED_SCENARIOS = ("rated-sine-10hz", "rated-sine-5hz", "rated-chirp", "rated-sine-1hz", "rated-random",
                   "rated-step")
MIN_DURATION_S = 10.0       # issue 19: a 4 s run missed the edge of the 5 and 10 Hz sines


@dataclass(frozen=True)
class MinMargin:
    """The minimum gain margin on K1 over a set of scenarios, and the scenario that sets it.
    per_scenario: {scenario: (lo, hi)}, stable at K1 x lo, unstable at hi (hi inf: stable up to
    g_max); a scenario not bisected (stable at the minimum's bracket) has hi None: its margin is
    at least lo. tests: the number of stability tests made (two runs each)."""
    minimum: float
    scenario: str
    per_scenario: Mapping[str, tuple[float, float | None]]
    tests: int

    def text(self) -> str:
        """ "1.94 (rated-sine-10hz; rated-sine-5hz 1.95, rated-chirp >= 1.93, ...)" """
        def one(lo, hi):
            return f">= {lo:.3g}" if hi is None else "inf" if math.isinf(hi) else f"{_edge(lo, hi):.3g}"
        rest = ", ".join(f"{s} {one(*b)}" for s, b in self.per_scenario.items() if s != self.scenario)
        return f"{self.minimum:.3g} ({self.scenario}" + (f"; {rest})" if rest else ")")


def rated_setups(setup: SimSetup, scenarios=RATED_SCENARIOS,
                 min_duration_s: float = MIN_DURATION_S) -> dict[str, SimSetup]:
    """{scenario: setup} of `setup` (its plant, model, period, switches, drive) on each scenario,
    run for max(its own duration, min_duration_s)."""
    out = {}
    for name in scenarios:
        sc = get_scenario(name)
        out[name] = replace(setup, scenario=sc.with_(duration_s=max(sc.duration_s, min_duration_s)))
    return out


def min_margin(setups: Mapping[str, SimSetup], controller: str, gains, g_max: float = 64.0,
               rel_tol: float = 0.02) -> MinMargin:
    """The minimum over `setups` ({scenario: setup}, e.g. rated_setups) of the K1 gain margin,
    to rel_tol, and the scenario that sets it. The first scenario is bisected; each next one is
    tested at the stable end of the current minimum's bracket and bisected only if unstable
    there (its edge is then below): 6 scenarios cost the bisection of one plus one test per
    other scenario where the first one sets the minimum."""
    if not setups:
        raise ValueError("min_margin needs at least one scenario")
    count = [0]
    per: dict[str, tuple[float, float | None]] = {}
    best = None
    for name, setup in setups.items():
        def stable(g: float, setup=setup) -> bool:
            count[0] += 1
            return instability(setup, controller, gains, g) is None

        if best is None:
            lo, hi = _bracket(stable, g_max, rel_tol)
        elif per[best][0] == 0.0 or stable(per[best][0]):
            per[name] = (per[best][0], None)
            continue
        else:
            lo, hi = _bracket(stable, g_max, rel_tol, below=per[best][0])
        per[name] = (lo, hi)
        best = name
    lo, hi = per[best]
    return MinMargin(_edge(lo, hi), best, per, count[0])


LIMIT_CYCLE_NM = 1.0        # issue 19: error content above OSC_HZ below 1 N.m rms ...
GROWTH = 1.2                # ... and not growing: the last quarter's at most 1.2 x the third's
GROWTH_FLOOR_NM = 0.5       # (below half the limit the content is the forced response's and the chatter's)
FORCING_GROWS = ("rated-chirp",)    # its frequency rises over the run: so does its forced error
# a sine's forced harmonics set apart only below this (a 10 Hz sine's 3rd-5th): a periodic content
# above it is a limit cycle locked to the forcing (measured: 85 Hz = 17 x 5 Hz on the rated 5 Hz sine)
FORCED_HARMONICS_HZ = 60.0


def periodic_part_removed(x: np.ndarray, dt: float, f_hz: float | None) -> np.ndarray:
    """x less its part that repeats with period 1 / f_hz (the mean over its whole periods, tiled):
    the forced response of a loop driven by a sine of f_hz and its harmonics, whatever their
    shape. x itself when f_hz is None or its period is not a whole number of samples or x holds
    fewer than two periods."""
    if f_hz is None or f_hz <= 0.0:
        return x
    n0 = 1.0 / (f_hz * dt)
    m = x.size // int(round(n0)) if abs(n0 - round(n0)) < 1e-9 else 0
    if m < 2:
        return x
    n0 = int(round(n0))
    whole = x[x.size - m * n0:]
    return whole - np.tile(whole.reshape(m, n0).mean(axis=0), m)


def _free_rms(x: np.ndarray, dt: float, f0: float | None) -> float:
    """RMS above OSC_HZ of x less a sine's forced harmonics below FORCED_HARMONICS_HZ."""
    rest = periodic_part_removed(x, dt, f0)
    if rest is x:
        return high_passed_rms(x, dt, OSC_HZ)
    periodic = x[x.size - rest.size:] - rest
    return math.hypot(high_passed_rms(rest, dt, OSC_HZ), high_passed_rms(periodic, dt, FORCED_HARMONICS_HZ))


def stability(setup: SimSetup, controller: str, gains) -> str | None:
    """Why a run is not stable on the bench's terms (None: it is), issue 19's rule: it trips a
    protection (the setup's, on); its error above OSC_HZ over the second half is LIMIT_CYCLE_NM
    rms or more; or that content grows (the last quarter's above GROWTH x the third quarter's and
    above GROWTH_FLOOR_NM; not judged on a scenario whose forcing grows by design,
    FORCING_GROWS). On a sine scenario the content that repeats with the sine's period below
    FORCED_HARMONICS_HZ (the forced response's harmonics: a 10 Hz sine's third is at 30 Hz) is
    set apart: the reason
    starts "limit cycle" / "growing" for what remains, "harmonics" when only the forced
    harmonics reach LIMIT_CYCLE_NM (a fail of the rule as written, not a limit cycle)."""
    run = simulate_fast(setup, controller, gains)
    if run.tripped:
        return f"tripped: {run.trip_name} at {run.trip_sample * setup.dt:.3g} s"
    return _unsteady(setup, run.error)


def _unsteady(setup: SimSetup, error: np.ndarray) -> str | None:
    """`stability`'s verdict on an untripped run's torque error."""
    n = error.size
    f0 = getattr(setup.scenario.actuator, "frequency_hz", None)
    half = error[n // 2:]
    total = high_passed_rms(half, setup.dt, OSC_HZ)
    free = _free_rms(half, setup.dt, f0)
    if free >= LIMIT_CYCLE_NM:
        return f"limit cycle: {free:.3g} N.m rms above {OSC_HZ:g} Hz ({total:.3g} with the forced harmonics)"
    third = _free_rms(error[n // 2:3 * n // 4], setup.dt, f0)
    last = _free_rms(error[3 * n // 4:], setup.dt, f0)
    if setup.scenario.name not in FORCING_GROWS and last > GROWTH * third and last > GROWTH_FLOOR_NM:
        return f"growing: {third:.3g} -> {last:.3g} N.m rms above {OSC_HZ:g} Hz"
    if total >= LIMIT_CYCLE_NM:
        return (f"harmonics: {total:.3g} N.m rms above {OSC_HZ:g} Hz, of the {f0:g} Hz forcing "
                f"({free:.3g} N.m without them)")
    return None


def bench_setups(base: SimSetup, plants, min_duration_s: float = MIN_DURATION_S) -> list[SimSetup]:
    """The runs `--stable` judges: every rated scenario (>= min_duration_s) on each plant of
    `plants` (an iterable of PlantParams), protections on, each plant's sines at its own
    envelope (elsd.scenario.on_bench; base.params: the ratings they were sized on)."""
    out = []
    for plant in plants:
        for setup in rated_setups(base.on(plant), min_duration_s=min_duration_s).values():
            out.append(replace(setup, scenario=on_bench(setup.scenario, plant, base.params)))
    return out


def stable_runs(setups, controller: str, pack, wave: int = 8) -> np.ndarray:
    """True per gain vector of pack where `stability` is None on every setup (the same runs and
    criteria, batched on run_jobs: several vectors and, when few are left, several setups per
    wave); a vector's runs stop at its first unstable one, but for the rest of its wave."""
    pack = np.atleast_2d(np.asarray(pack, dtype=np.float64))
    ok = np.ones(len(pack), dtype=bool)
    prepared = [(s, s.signals()) for s in setups]
    pos = 0
    while pos < len(prepared):
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            break
        count = max(1, min(len(prepared) - pos, -(-wave // idx.size)))
        block = prepared[pos:pos + count]
        batch, traces = run_jobs([(s, pack[a], sig) for s, sig in block for a in idx], controller, record=True)
        for b, (s, sig) in enumerate(block):
            for i, a in enumerate(idx):
                j = b * idx.size + i
                if ok[a] and (batch.trips[j] != TRIP_NONE or _unsteady(s, traces[j, TR_ERR, :sig.shape[1]]) is not None):
                    ok[a] = False
        pos += count
    return ok


def main(argv: list[str] | None = None) -> int:
    """python -m elsd.sim.margin GAIN_FILE... : the K1 gain margin of each file, the minimum over
    every rated scenario (>= 10 s each), on the nominal plant and on each joint corner at
    --joint S; with --stable S, whether every joint corner at S is stable on every rated scenario
    (`stability`, protections on, each corner's sines at its own envelope: elsd.scenario.on_bench)."""
    import argparse
    import sys
    import time

    from elsd.gains import load_gain_file
    from elsd.schema import ConfigError
    from elsd.sim.corners import joint_corners, k1_factor
    from plant_emulator.params import load_params, load_uncertainty

    ap = argparse.ArgumentParser(prog="python -m elsd.sim.margin", description=main.__doc__)
    ap.add_argument("gain_files", nargs="+")
    ap.add_argument("--params", default=None, help="plant parameter file (YAML); a std moves its corners")
    ap.add_argument("--joint", type=float, action="append", default=[], metavar="S",
                    help="also the margin on every joint corner at +-S (e.g. 0.2); repeatable")
    ap.add_argument("--stable", type=float, action="append", default=[], metavar="S",
                    help="check every joint corner at +-S stable on every rated scenario (e.g. 0.3)")
    ap.add_argument("--duration", type=float, default=MIN_DURATION_S, help="least run length [s]")
    args = ap.parse_args(argv)
    try:
        params = load_params(args.params)
        uncertainty = load_uncertainty(args.params)
        files = {path: load_gain_file(path) for path in args.gain_files}
        for s in (*args.joint, *args.stable):
            joint_corners(params, s, uncertainty=uncertainty)
    except (ConfigError, ValueError) as exc:
        print(f"python -m elsd.sim.margin: error: {exc}", file=sys.stderr)
        return 2
    for path, gf in files.items():
        base = SimSetup(get_scenario(RATED_SCENARIOS[0]), params, gf.period_s, options=gf.options,
                        command=gf.command_quantity)
        t0 = time.perf_counter()
        m = min_margin(rated_setups(base, min_duration_s=args.duration), gf.controller, gf.gains)
        print(f"{path}: nominal: K1 margin {m.text()} [{m.tests} tests, {time.perf_counter() - t0:.1f} s]",
              flush=True)
        for s in args.joint:
            t0, worst, tests = time.perf_counter(), None, 0
            for name, plant in joint_corners(params, s, gf.command_quantity, uncertainty).items():
                mc = min_margin(rated_setups(base.on(plant), min_duration_s=args.duration), gf.controller, gf.gains)
                tests += mc.tests
                print(f"  joint +-{s:g} {name} (K1 x {k1_factor(params, plant, gf.command_quantity):.3g}): "
                      f"{mc.text()}", flush=True)
                if worst is None or mc.minimum < worst[0]:
                    worst = (mc.minimum, name, mc.scenario)
            print(f"{path}: joint +-{s:g}: minimum K1 margin {worst[0]:.3g} on {worst[1]}, {worst[2]} "
                  f"[{tests} tests, {time.perf_counter() - t0:.1f} s]", flush=True)
        for s in args.stable:
            t0, bad, runs = time.perf_counter(), [], 0
            for name, plant in joint_corners(params, s, gf.command_quantity, uncertainty).items():
                for sc, setup in rated_setups(base.on(plant), min_duration_s=args.duration).items():
                    runs += 1
                    # protections on: each corner at its own envelope (the bench it is, on_bench)
                    setup = replace(setup, scenario=on_bench(setup.scenario, plant, params))
                    why = stability(setup, gf.controller, gf.gains)
                    if why is not None:
                        bad.append(f"{name} / {sc}: {why}")
            forced = sum(": harmonics:" in b for b in bad)
            print(f"{path}: joint +-{s:g}: {runs - len(bad)} of {runs} runs stable by the rule as written, "
                  f"{runs - len(bad) + forced} with the sines' forced harmonics set apart"
                  + "".join(f"\n  {b}" for b in bad) + f" [{time.perf_counter() - t0:.1f} s]", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

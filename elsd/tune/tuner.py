"""Offline tuning: GWO over the batch simulation engine, or Ziegler-Nichols on the model, to a
gain file (with the convergence curve as CSV and PNG beside it)."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

import elsd
from elsd.control import ControlOptions, controller_spec
from elsd.experiments.output import plot_convergence, write_csv
from elsd.gains import (DEFAULT_GAIN_FILES, GainFile, default_gain_path, load_gain_file,
                        write_gain_file)
from elsd.sim.engine import SimSetup, simulate_batch, simulate_fast
from elsd.scenario import get_scenario
from elsd.tune import gwo
from elsd.tune.robust import DEFAULT_RISK, DEFAULT_SET, LeaderScreen, RobustCost
from elsd.tune.zn import UltimateCycle, ultimate_cycle, zn_pid_gains
from elsd.schema import ConfigError
from plant_emulator.params import ARMATURE_VOLTAGE, PlantParams

ZN_SCENARIO = "thesis-step"     # the ultimate-cycle test is a linear-loop test: no input limits


@dataclass(frozen=True)
class TuneResult:
    """history: the best cost after each GWO iteration; feasible: whether that best is a cost
    (False: a robust tune's ranking penalty while no agent has kept every run untripped and the
    margin, or a diverged nominal run)."""
    gain_file: GainFile
    history: np.ndarray | None = None
    evaluations: int = 0
    cycle: UltimateCycle | None = None
    feasible: np.ndarray | None = None

    def __post_init__(self):
        if self.history is not None and self.feasible is None:
            object.__setattr__(self, "feasible", np.isfinite(self.history))


def tuning_bounds(controller: str, overrides: dict[str, tuple[float, float]] | None = None,
                  command: str = ARMATURE_VOLTAGE):
    """(lower, upper) arrays in gain order: the spec's tuning box for a drive taking `command`,
    with `overrides` (name: (lo, hi), within the admissible range) in place."""
    specs = controller_spec(controller).gains_for(command)
    bounds = {s.name: s.tuning for s in specs}
    for name, (lo, hi) in (overrides or {}).items():
        if name not in bounds:
            raise ValueError(f"--bounds: {controller} has no gain {name!r} (gains: {', '.join(bounds)})")
        adm = next(s.admissible for s in specs if s.name == name)
        if not adm[0] <= lo < hi <= adm[1]:
            raise ValueError(f"--bounds: {name} = {lo:g}:{hi:g} must satisfy "
                             f"{adm[0]:g} <= lower < upper <= {adm[1]:g}")
        bounds[name] = (lo, hi)
    names = [s.name for s in specs]
    return np.array([bounds[n][0] for n in names]), np.array([bounds[n][1] for n in names])


def _gain_file(controller, gains, setup, metric, cost, seed, method, notes=None) -> GainFile:
    return _file(controller, gains, setup.dt, setup.scenario.name, setup.params, setup.options,
                 metric, cost, seed, method, setup.command, notes)


def _file(controller, gains, period_s, scenario, params, options: ControlOptions, metric, cost, seed,
          method, command, notes=None, robust=None) -> GainFile:
    """The gain file of a tune; it names the controller's switches the gains were tuned with (the
    observer's bandwidth too, so that a later change of the default does not change this file)."""
    eso = options.observer == "eso"
    return GainFile(
        controller=controller, gains={k: float(v) for k, v in gains.items()}, period_s=period_s,
        scenario=scenario, cost_metric=metric, cost_value=float(cost), command_quantity=command,
        plant_params_sha256=params.digest, seed=seed, method=method,
        package_version=elsd.__version__,
        created_utc=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), notes=notes,
        compensation=options.compensation, observer=options.observer,
        observer_bandwidth_hz=options.observer_bandwidth_hz if eso else None,
        filter=options.filter, kalman=options.kalman if options.filter == "kalman" else None,
        law_options=dict(options.law_options) or None, robust=robust)


def _gwo_log(cost, controller, agents, iterations, seed, bounds, progress, command):
    """GWO over log10 of the gains: the optimum gains on this plant lie 2-4 decades below Table
    4.4's upper bounds (K1 = 1.6e5 N.m/s^2/V makes small gains strong), where a linear search
    box of [1e-4, 25] puts almost no agents (docs/model.md, "Tuning").
    Returns (gains by name, the GWO result, the notes naming the bounds)."""
    lb, ub = tuning_bounds(controller, bounds, command)
    result = gwo.minimize(lambda u: cost(10.0 ** u), np.log10(lb), np.log10(ub), agents=agents,
                          iterations=iterations, seed=seed, callback=progress)
    names = controller_spec(controller).gain_names
    gains = dict(zip(names, 10.0 ** np.asarray(result.x)))
    notes = "bounds " + ", ".join(f"{n}=[{lo:g}, {hi:g}]" for n, lo, hi in zip(names, lb, ub))
    return gains, result, notes


def tune_gwo(setup: SimSetup, controller: str, metric: str = "iae", agents: int = 20,
             iterations: int = 20, seed: int | None = None, bounds=None, progress=None) -> TuneResult:
    """GWO on the one scenario of `setup` (the thesis' nominal tune)."""
    sig = setup.signals()
    gains, result, notes = _gwo_log(lambda pack: simulate_batch(setup, controller, pack, metric, sig).costs,
                                    controller, agents, iterations, seed, bounds, progress, setup.command)
    return TuneResult(_gain_file(controller, gains, setup, metric, result.cost, seed, "gwo", notes),
                      np.asarray(result.history), result.evaluations)


def tune_robust(params: PlantParams, controller: str, scenario_set=DEFAULT_SET, measure: str = DEFAULT_RISK,
                metric: str = "iae", agents: int = 20, iterations: int = 20, seed: int | None = None,
                bounds=None, progress=None, dt: float = 1e-3,
                options: ControlOptions = ControlOptions(), executor=None,
                command: str = ARMATURE_VOLTAGE, uncertainty=None) -> TuneResult:
    """GWO on the risk over a scenario set x plant corners (elsd/tune/robust.py); the gain file's
    `robust` block names the set, the measure, the margin and the executor (None: this process;
    or one of elsd/campaign/executors.py, which evaluates each iteration's pack there: the same
    gains). An infeasible best (every gain vector tried tripped, diverged or lost the margin) is
    refused. command: what the loading drive takes (SimSetup.command). uncertainty: the
    parameter file's {field: std} (load_uncertainty): the corners of the fields it gives sit at
    their uncertainty, and the file's notes say where (elsd/sim/corners.py)."""
    cost = RobustCost(params, controller, scenario_set, measure, metric, dt, options, executor, command,
                      uncertainty)
    # screened: the runs and margin tests of vectors that cannot lead are not made (same result)
    gains, result, notes = _gwo_log(LeaderScreen(cost), controller, agents, iterations, seed, bounds, progress,
                                    command)
    if not cost.feasible(result.cost):
        raise ValueError(f"robust tune of {controller} on set {cost.set.name}: no gain vector tried "
                         f"keeps every run untripped and the K1 margin {cost.set.k1_margin:g}")
    notes = f"{notes}; risk {measure} over {len(cost.cases)} runs"
    if cost.set.stable_at_end:
        why = cost.unstable_on(np.array(list(gains.values())))
        if why is not None:
            raise ValueError(f"robust tune of {controller} on set {cost.set.name}: the best gain vector is "
                             f"not stable on {why}; tune on --set {cost.set.name}-stable, which checks "
                             f"every vector that could lead")
        notes += f"; stable on {len(cost.stable_setups)} runs of the joint corners and Monte Carlo plants"
    if cost.uncertainty:
        notes += f"; corners from the parameter file's std: {cost.corner_text()}"
    gf = _file(controller, gains, dt, cost.set.name, params, options, metric, result.cost, seed, "gwo",
               command, notes, cost.provenance())
    history = np.asarray(result.history)
    return TuneResult(gf, history, result.evaluations, feasible=history < cost.infeasible_floor)


def gain_file_cost(gf: GainFile, params: PlantParams, uncertainty=None) -> float:
    """The cost of a gain file's gains recomputed as its provenance says it was made, the
    corners at `uncertainty` (the parameter file's std, load_uncertainty); ValueError if these
    are not the corners the file names."""
    if gf.robust is None:
        setup = SimSetup(get_scenario(gf.scenario), params, gf.period_s, options=gf.options,
                         command=gf.command_quantity)
        return simulate_fast(setup, gf.controller, gf.gains, gf.cost_metric).cost
    cost = RobustCost(params, gf.controller, gf.robust.set, gf.robust.risk, gf.cost_metric, gf.period_s,
                      gf.options, command=gf.command_quantity, uncertainty=uncertainty)
    if cost.provenance().corners != gf.robust.corners:
        raise ValueError(f"the gain file was tuned on corners {', '.join(gf.robust.corners)}, these are "
                         f"{', '.join(cost.provenance().corners)}: give the parameter file's uncertainty")
    return float(cost(controller_spec(gf.controller).gain_values(gf.gains))[0])


def tune_zn(setup: SimSetup, metric: str = "iae") -> TuneResult:
    zn_setup = SimSetup(get_scenario(ZN_SCENARIO).with_(duration_s=2.0), setup.params, setup.dt, setup.substep_s,
                        command=setup.command)
    cycle = ultimate_cycle(zn_setup)
    gains = zn_pid_gains(cycle)
    cost = simulate_fast(setup, "pid", gains, metric).cost
    kp_unit = controller_spec("pid").gains_for(setup.command)[0].unit
    notes = f"Ziegler-Nichols closed loop: K_u = {cycle.K_u:.6g} {kp_unit}, P_u = {cycle.P_u:.6g} s"
    if not math.isfinite(cost):
        raise ValueError(f"ZN gains {gains} are unstable on scenario {setup.scenario.name}")
    return TuneResult(_gain_file("pid", gains, setup, metric, cost, None, "zn", notes), cycle=cycle)


def output_paths(out: Path, convergence: bool) -> list[Path]:
    """The files a tuning run writes: the gain file and, for GWO, <stem>.convergence.csv/.png."""
    if not convergence:
        return [out]
    return [out, out.with_name(out.stem + ".convergence.csv"), out.with_name(out.stem + ".convergence.png")]


def write_outputs(result: TuneResult, out: Path) -> list[Path]:
    """Gain file, and for GWO the convergence curve as <stem>.convergence.csv/.png beside it."""
    write_gain_file(out, result.gain_file)
    written = output_paths(out, result.history is not None)
    if result.history is not None:
        it = np.arange(1, len(result.history) + 1)
        _, csv_path, png_path = written
        write_csv(csv_path, {"iteration": it, "best_cost": result.history,
                             "feasible": result.feasible.astype(int)})
        gf = result.gain_file
        plot_convergence(png_path, result.history, result.feasible, convergence_title(gf), cost_label(gf))
    return written


# The costs are integrals over the run of the torque error e [N*m] (elsd.metrics).
COST_UNITS = {"iae": "N·m·s", "ise": "N²·m²·s", "itae": "N·m·s²"}


RISK_LABELS = {"worst": "worst-case", "mean+2std": "mean + 2σ"}


def cost_label(gf: GainFile) -> str:
    """Axis label of a gain file's cost, with its unit: "best IAE [N·m·s]", or for a robust tune
    "best worst-case IAE over the set [N·m·s]"."""
    metric = gf.cost_metric
    if gf.robust is None:
        return f"best {metric.upper()} [{COST_UNITS[metric]}]"
    return f"best {RISK_LABELS[gf.robust.risk]} {metric.upper()} over the set [{COST_UNITS[metric]}]"


def convergence_title(gf: GainFile) -> str:
    seed = "no seed" if gf.seed is None else f"seed {gf.seed}"
    where = gf.scenario if gf.robust is None else f"the {gf.robust.set} set"
    return f"GWO convergence: {gf.controller.upper()} on {where}, {seed}"


def compare_with_shipped(result: TuneResult, setup: SimSetup, uncertainty=None) -> str:
    """One line: how this result's cost compares with the shipped gain file of the same
    controller and method (elsd/data/gains/, read now: it may have been replaced) tuned the same
    way: a robust result against the robust file, a single-scenario result against the one of
    its scenario (the robust files' nominal counterparts are in elsd/data/gains/nominal/). Both
    costs are evaluated now on `setup` (a robust one on the corners at `uncertainty`, as the
    tune's), so that a changed model, period or parameter file compares like with like."""
    gf = result.gain_file
    name = f"{gf.controller}_{gf.method}"
    if name not in DEFAULT_GAIN_FILES:
        return f"no shipped gain file for {gf.controller} tuned by {gf.method} to compare with"
    tried = []
    command = gf.command_quantity
    for nominal in (False, True) if command == ARMATURE_VOLTAGE else (False,):
        path = default_gain_path(name, nominal=nominal, command=command)
        label = f"nominal/{path.name}" if nominal else path.name
        try:
            shipped = load_gain_file(path, expect_controller=gf.controller, expect_command=command)
        except ConfigError as exc:       # this run's files are written: report, do not fail it
            return f"cannot compare with the shipped gain file: {exc}"
        if shipped.scenario == gf.scenario and (shipped.robust is None) == (gf.robust is None):
            break
        tried.append(f"{label} was tuned on {shipped.scenario}")
    else:
        return (f"no shipped gain file for {gf.controller} ({gf.method}) on {gf.scenario} to compare "
                f"with: the shipped {' and '.join(tried)}")
    if gf.robust is None:    # the shipped gains with their own switches, on this run's scenario
        theirs = simulate_fast(replace(setup, options=shipped.options), gf.controller, shipped.gains,
                               gf.cost_metric).cost
    elif shipped.robust.risk != gf.robust.risk:
        return (f"no shipped gain file for {gf.controller} ({gf.method}) on {gf.scenario} with risk "
                f"{gf.robust.risk} to compare with")
    else:                   # the shipped gains with their own switches, through this run's set
        cost = RobustCost(setup.params, gf.controller, gf.robust.set, gf.robust.risk, gf.cost_metric,
                          setup.dt, shipped.options, command=setup.command, uncertainty=uncertainty)
        theirs = float(cost(controller_spec(gf.controller).gain_values(shipped.gains))[0])
        theirs = theirs if cost.feasible(theirs) else math.inf
    ours = gf.cost_value
    metric = gf.cost_metric.upper()
    if not math.isfinite(theirs):
        verdict = "the shipped gains are unstable here"
    elif math.isclose(ours, theirs, rel_tol=1e-3):
        verdict = "the same as the shipped gains"
    else:
        better = "lower (better)" if ours < theirs else "higher (worse)"
        verdict = f"{abs(ours / theirs - 1) * 100:.1f} % {better} than the shipped gains"
    return (f"{metric} {ours:.4g} on {gf.scenario}: {verdict} ({label}: {metric} {theirs:.4g} "
            f"evaluated now, {shipped.cost_metric.upper()} {shipped.cost_value:.4g} in the file)")

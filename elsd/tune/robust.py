"""Robust tuning: one cost for a gain vector over a scenario set x plant corners.

Every scenario of the set runs on every corner plant (the nominal plant is one of them) with the
controller built on the *nominal* loading model, as on the bench, where the controller does not
know which plant it drives. The runs' costs (IAE by default) are reduced to one number by a
declared risk measure (`RISKS`):

- worst:      the largest run cost (min-max tuning);
- mean+2std:  mean + 2 standard deviations (population) over the runs.

A run that trips a protection or diverges makes the gain vector infeasible under either measure,
and so does a trip in one of the set's guards, the other rated scenarios (step, random) on the
nominal plant, which every shipped gain file must pass but whose cost is not the risk's.
The stability-margin constraint (gain margin >= k1_margin on K1 = K_s K_d / (N J_d), for a torque
drive K_s k_T / (N J_d), elsd/sim/margin.py) is the
margin scan's own stability test (elsd/sim/margin.py `instability`) at K1 x k1_margin on the
set's margin scenario (a set with margin_scenarios: on every one of them, 10 s each, issue 19),
for every gain vector that passes all runs; one that fails it is infeasible. "The K1 x 2 run must not trip" is not cheaper and passed 3 of 35 compensated STSMCs
the scan finds unstable (docs/model.md, "Robust tuning").

Infeasible is not +inf for the optimizer: in the default box almost no gain vector passes every
run (0 of 60 random PIDs without compensation, tests/bench/bench_robust_tune.py --survey), and a pack
of +inf wolves has nothing to follow. An infeasible vector costs `infeasible_floor * (1 + lost)`,
lost in (0, 1] the mean over the runs, the guards and the margin test of the fraction each lost
(a run: the part after its trip; the runs after a trip are not made, to save time, and count as
lost, as does the margin test when failed or not made), so the pack is led toward feasibility
(Deb's rule: any feasible vector beats any infeasible one, and among infeasible ones, the
smaller violation wins). How the checks are made does not change a leader or a cost that could
lead (RobustCost.__call__, tests/unit/test_robust_tune.py): the runs go in waves over cases x
vectors on both cores (elsd/sim/margin.py run_jobs), the margin tests batched (stable_pack), and
once three feasible vectors lead (an infeasible vector then cannot lead, whatever share it lost)
the cheapest-to-fail checks come first: the guards, the first margin scenario, then the cases in
the order of the feasible vectors' costs (docs/measurements/issue19-speed.md). The floor is above every feasible risk: an untripped run never sees
|T| above the torque limit, so |e| <= limit + max|T_ref| bounds each run's cost by M, and both
measures by 2 M (a population std of values in [0, M] is at most M / 2).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from elsd.control import ControlOptions
from elsd.experiments import tracking, tripped_text
from elsd.experiments.output import markdown_table
from elsd.gains import GainFile, RobustProvenance
from elsd.sim.corners import corners, describe, joint_corners, k1_factor, monte_carlo
from elsd.sim.engine import LIM_TORQUE, TRIP_NONE, Batch, SimSetup, simulate_batch, simulate_fast
from elsd.sim.margin import (MIN_DURATION_S, RATED_SCENARIOS, bench_setups, instability, min_margin, rated_setups,
                             run_jobs, stability, stable_pack, stable_runs)
from elsd.scenario import SIG_T_REF, get_scenario
from plant_emulator.params import ARMATURE_VOLTAGE, PlantParams


def _worst(costs: np.ndarray) -> np.ndarray:
    return costs.max(axis=0)


def _mean_plus_2std(costs: np.ndarray) -> np.ndarray:
    return costs.mean(axis=0) + 2.0 * costs.std(axis=0)


# keys: elsd.gains.RISK_MEASURES, the names a gain file may hold
RISKS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"worst": _worst, "mean+2std": _mean_plus_2std}


def risk(costs: np.ndarray, measure: str) -> np.ndarray:
    """Risk of each column of costs (runs x gain vectors)."""
    return RISKS[measure](np.asarray(costs, dtype=np.float64))


@dataclass(frozen=True)
class MonteCarlo:
    """A seeded sample of n plants with independent factors within +-spread on J_d, K_s, the
    drive's gain and J_a (elsd/sim/corners.py monte_carlo)."""
    n: int
    seed: int
    spread: float = 0.3
    distribution: str = "uniform"


@dataclass(frozen=True)
class ScenarioSet:
    """scenarios x plants are the runs the risk is taken over; the plants are the single corners
    (`corners`: names in elsd/sim/corners.py corners(), None: all of them), then the joint
    corners at each spread of `joint` (joint_corners: 16 each), then the Monte Carlo sample
    (`monte_carlo`). guards: scenarios that must not trip on the nominal plant (their cost is not
    in the risk). The margin: the loop must stay stable with the nominal plant's K1 x k1_margin
    on margin_scenario run for margin_duration_s, or, where margin_scenarios is given, on every
    one of them, each run for at least margin_duration_s. duration_s: None runs each scenario for
    its own duration, a number shortens the risk's and the guards' runs (quick tunes, tests).
    screen: order the runs cheapest-to-fail first (the guards, then the plants of the highest K1
    first, and within each plant the scenarios in the set's order) so that a vector that trips
    anywhere is dropped after the fewest runs; a feasible vector's cost is the same either way."""

    name: str
    description: str
    scenarios: tuple[str, ...]
    corners: tuple[str, ...] | None     # names in elsd/sim/corners.py; None: all of them
    margin_scenario: str
    guards: tuple[str, ...] = ()
    k1_margin: float = 2.0
    # the bandwidth experiment's gain-margin run (elsd/experiments/__init__.py), so that the
    # constraint and the reported margin are the same test
    margin_duration_s: float = 4.0
    duration_s: float | None = None
    joint: tuple[float, ...] = ()
    monte_carlo: MonteCarlo | None = None
    margin_scenarios: tuple[str, ...] | None = None
    screen: bool = False
    # feasibility only (no cost): every rated scenario (>= margin_duration_s) on the joint corners
    # at each spread of stable_joint and the plants of stable_monte_carlo, protections on, each
    # plant's sines at its own envelope, must be stable by elsd.sim.margin `stability` (no trip,
    # no limit cycle: what `python -m elsd.sim.margin --stable` judges); checked only for the
    # vectors that pass every run and the margin and could lead; with stable_at_end, for the
    # tune's result only (tune_robust refuses a result that fails them): the search and its
    # result are the set's without the checks, which cost 144 runs of 10 s a vector checked
    stable_joint: tuple[float, ...] = ()
    stable_monte_carlo: MonteCarlo | None = None
    stable_at_end: bool = False


SCENARIO_SETS = {
    "robust": ScenarioSet(
        "robust", "rated 1, 5, 10 Hz sines and the rated chirp on the nominal plant and its corners",
        ("rated-sine-1hz", "rated-sine-5hz", "rated-sine-10hz", "rated-chirp"),
        None, margin_scenario="rated-sine-1hz", guards=("rated-step", "rated-random")),
    # The torque drive's tuning set: the 1 Hz sine on every corner. Its motor (350 N*m peak) can
    # follow the rated 5 and 10 Hz sines on the nominal plant, but a GWO run on the full set above
    # reaches only a worst IAE of 250.9 N*m*s (STSMC) there: docs/model.md, "Torque input".
    "robust-1hz": ScenarioSet(
        "robust-1hz", "the rated 1 Hz sine on the nominal plant and its corners (the torque "
        "drive's tuning set)",
        ("rated-sine-1hz",), None, margin_scenario="rated-sine-1hz", guards=("rated-step", "rated-random")),
    # issue 19: the plants where the errors add up (J_d, K_s, K_d and J_a moved together) and a
    # seeded sample inside that box; the K1 margin held on every rated scenario, 10 s each.
    # Not the README's default: a tune on it takes longer than the 90 s target
    # (tests/bench/bench_robust_tune.py --set robust-joint).
    "robust-joint": ScenarioSet(
        "robust-joint", "rated 1, 5, 10 Hz sines and the rated chirp on the nominal plant, its single "
        "corners, the 16 joint +-30 % corners and 8 Monte Carlo plants within +-30 % (seed 1); the K1 "
        "margin on every rated scenario",
        ("rated-sine-1hz", "rated-sine-5hz", "rated-sine-10hz", "rated-chirp"), None,
        margin_scenario="rated-sine-10hz", guards=("rated-step", "rated-random"), margin_duration_s=MIN_DURATION_S,
        joint=(0.3,), monte_carlo=MonteCarlo(8, 1, 0.3), margin_scenarios=RATED_SCENARIOS, screen=True),
    # issue 19: the README's set with the K1 margin x 3 held on every rated scenario, 10 s each
    # (the joint +-20 % box spans K1 x 0.53-1.8: 3 / 1.8 leaves 1.67 on its strongest corner).
    # With the torque rate by the backward difference (--filter none: the SVF lags 37 deg at
    # the loop's 84 Hz phase crossover) it makes elsd/data/gains/stsmc_gwo.yaml
    # (docs/measurements/issue19-margin.md).
    "robust-margin": ScenarioSet(
        "robust-margin", "rated 1, 5, 10 Hz sines and the rated chirp on the nominal plant and its "
        "corners; the K1 margin x 3 on every rated scenario; the result stable (no trip, no limit "
        "cycle) on every rated scenario on the 16 joint +-20 % corners and 8 Monte Carlo plants "
        "within +-20 % (seed 1)",
        ("rated-sine-1hz", "rated-sine-5hz", "rated-sine-10hz", "rated-chirp"), None,
        margin_scenario="rated-sine-10hz", guards=("rated-step", "rated-random"), k1_margin=3.0,
        margin_duration_s=MIN_DURATION_S, margin_scenarios=RATED_SCENARIOS, screen=True,
        stable_joint=(0.2,), stable_monte_carlo=MonteCarlo(8, 1, 0.2), stable_at_end=True),
}
# issue 19 item 4 in the search: the same checks for every vector that could lead, not only the
# result (docs/measurements/issue19-speed.md: 6 min 11 s under load, another optimum)
SCENARIO_SETS["robust-margin-stable"] = replace(
    SCENARIO_SETS["robust-margin"], name="robust-margin-stable",
    description=SCENARIO_SETS["robust-margin"].description.replace("; the result stable", "; stable"),
    stable_at_end=False)
DEFAULT_SET = "robust"
DEFAULT_RISK = "worst"


# the runs a wave of the cost (RobustCost.__call__) or of the margin tests (stable_pack) aims at:
# enough for both cores to stay busy when few vectors are left, few enough that little is run
# that the one-case-at-a-time order would have skipped
WAVE_RUNS = 8


@dataclass(frozen=True)
class Case:
    """One run of the set: a scenario on a plant (setup.params), the controller on the nominal model."""
    scenario: str
    corner: str
    setup: SimSetup
    sig: np.ndarray


class RobustCost:
    """cost(pack) -> risk per gain vector, the function GWO minimizes (pack: agents x gains)."""

    def __init__(self, params: PlantParams, controller: str, scenario_set: str | ScenarioSet = DEFAULT_SET,
                 measure: str = DEFAULT_RISK, metric: str = "iae", dt: float = 1e-3,
                 options: ControlOptions = ControlOptions(), executor=None,
                 command: str = ARMATURE_VOLTAGE, uncertainty: Mapping[str, float] | None = None):
        """executor: None runs here, each case for the vectors not tripped yet; an executor
        (elsd/campaign/executors.py) gets every case of a pack at once, as tasks (the cost is the
        same: a run's result does not depend on which others are made). command: what the
        loading drive takes (SimSetup.command); its corners move that drive's gain.
        uncertainty: {field: std} of the parameter file (load_uncertainty): the corners of the
        fields it gives sit at their uncertainty (elsd/sim/corners.py); ValueError if one cannot."""
        self.executor = executor
        self.wave_runs = WAVE_RUNS
        # the cost of each case summed over the feasible vectors seen (the order of early checks)
        self._seen_n = 0
        self.command = command
        self.uncertainty = dict(uncertainty or {})
        if isinstance(scenario_set, str):
            if scenario_set not in SCENARIO_SETS:
                raise ValueError(f"scenario set must be one of {', '.join(SCENARIO_SETS)}, got {scenario_set!r}")
            scenario_set = SCENARIO_SETS[scenario_set]
        if measure not in RISKS:
            raise ValueError(f"risk measure must be one of {', '.join(RISKS)}, got {measure!r}")
        self.set, self.measure, self.metric, self.controller = scenario_set, measure, metric, controller
        self.params, self.dt, self.options = params, dt, options
        plants = set_plants(params, scenario_set, command, self.uncertainty)
        self.cases = [self._case(name, corner, plant)
                      for name in scenario_set.scenarios for corner, plant in plants.items()]
        self.guard_cases = [self._case(name, "nominal", params) for name in scenario_set.guards]
        # the margin test's criteria are fractions of its run: never shortened by duration_s
        base = SimSetup(get_scenario(scenario_set.margin_scenario), params, dt, options=options, command=command)
        if scenario_set.margin_scenarios is None:
            self.margin_setups = (replace(base, scenario=base.scenario.with_(duration_s=scenario_set.margin_duration_s)),)
        else:
            self.margin_setups = tuple(rated_setups(base, scenario_set.margin_scenarios,
                                                    scenario_set.margin_duration_s).values())
        self.margin_setup = self.margin_setups[0]
        # the feasibility plants, the strongest K1 first (a too-strong loop limit-cycles there)
        extra = {}
        for spread in scenario_set.stable_joint:
            extra.update(joint_corners(params, spread, command, self.uncertainty))
        smc = scenario_set.stable_monte_carlo
        if smc is not None:
            extra.update(monte_carlo(params, smc.n, smc.seed, smc.spread, smc.distribution, command,
                                     self.uncertainty))
        strongest = sorted(extra.items(), key=lambda item: -k1_factor(params, item[1], command))
        stable_base = replace(base, scenario=get_scenario(scenario_set.margin_scenario))
        self.stable_setups, self.stable_labels = [], []
        for name, plant in strongest:
            for setup in bench_setups(stable_base, (plant,), scenario_set.margin_duration_s):
                self.stable_setups.append(setup)
                self.stable_labels.append(f"{name} / {setup.scenario.name}")
        self.infeasible_floor = 2.0 * max(self._cost_bound(c) for c in self.cases)
        self._seen = np.zeros(len(self.cases))
        if scenario_set.screen:
            # the plants of the highest K1 first (the ones a too-strong loop trips on), stable
            # sort: the cost of a vector that passes them all is the same as in the set's order
            k1 = {c: k1_factor(params, p, command) for c, p in plants.items()}
            self.run_order = sorted(range(len(self.cases)), key=lambda i: -k1[self.cases[i].corner])
        else:
            self.run_order = list(range(len(self.cases)))

    def _case(self, scenario: str, corner: str, plant: PlantParams) -> Case:
        sc = get_scenario(scenario)
        if self.set.duration_s is not None:
            sc = sc.with_(duration_s=self.set.duration_s)
        setup = SimSetup(sc, self.params, self.dt, options=self.options, command=self.command).on(plant)
        return Case(scenario, corner, setup, setup.signals())

    def _cost_bound(self, case: Case) -> float:
        """The largest cost an untripped run of the case can have (inf without protections)."""
        e_max = case.setup.limits()[LIM_TORQUE] + np.max(np.abs(case.sig[SIG_T_REF]))
        duration = case.sig.shape[1] * case.setup.dt
        return {"iae": e_max * duration, "ise": e_max**2 * duration, "itae": e_max * duration**2 / 2}[self.metric]

    def runs(self, pack) -> np.ndarray:
        """Cost of every run (cases x gain vectors), in self.cases' order; +inf where it tripped."""
        pack = np.atleast_2d(pack)
        return np.stack([simulate_batch(c.setup, self.controller, pack, self.metric, c.sig).costs
                         for c in self.cases])

    def margin_kept(self, pack, start: int = 0) -> np.ndarray:
        """True where the loop is stable with K1 x k1_margin (the margin scan's test) on every
        margin scenario from the start-th (a vector's tests stop at its first failure)."""
        pack = np.atleast_2d(pack)
        if self.executor is None or len(pack) == 0:
            return stable_pack(self.margin_setups[start:], self.controller, pack, self.set.k1_margin,
                               self.wave_runs)
        chunks = np.array_split(np.arange(len(pack)), min(len(pack), self.executor.workers))
        items = [(self.margin_setups[start:], self.controller, pack[c], self.set.k1_margin, c) for c in chunks]
        kept = np.zeros(len(pack), dtype=bool)
        for item, result in self.executor.map(_margin_test, items):
            kept[item[-1]] = result
        return kept

    def _all_cases(self, cases, pack) -> list[Batch] | None:
        """Every case's batch for the whole pack on the executor (None without one)."""
        if self.executor is None:
            return None
        out: list = [None] * len(cases)
        items = [(c.setup, self.controller, pack, self.metric, i) for i, c in enumerate(cases)]
        for item, batch in self.executor.map(_case_batch, items):
            out[item[-1]] = batch
        return out

    def __call__(self, pack, above: float = np.inf) -> np.ndarray:
        """The cost of each gain vector. above: a cost that cannot lead (the pack's third-best
        so far, `LeaderScreen`): a vector shown to cost more than it (under `worst`, one run's
        cost above it) is not run further and gets that lower bound; a vector whose risk is at
        or above it skips the margin test and gets its risk. Either way it cannot be one of
        GWO's leaders, whose costs are exact: the tune's result is the same as with above = inf.

        Without an executor the runs are made in waves (elsd/sim/margin.py run_jobs): each wave
        runs the next cases in the order for the vectors still running, as many cases as make
        about `WAVE_RUNS` runs, in parallel over both the cases and the vectors; the wave's
        results are then taken case by case as the one-case-at-a-time order would (a vector
        tripped or pruned at one case of the wave ignores its later ones), so every cost, trip
        and lost share is that order's: only runs are added that the order would not make."""
        pack = np.atleast_2d(pack)
        g = len(self.guard_cases)
        made = self._all_cases((*self.guard_cases, *self.cases), pack)
        # With three feasible leaders (above below the floor) an infeasible vector cannot lead
        # whatever share it lost: its checks may then come in any order, and the cheapest to
        # fail come first: the first margin scenario's test (two runs; it fails most vectors
        # that pass every case) right after the guards, then the cases where the feasible
        # vectors seen so far cost most (where a vector that cannot lead passes `above` soonest).
        early = made is None and above < self.infeasible_floor
        run_order = self.run_order
        if early and self._seen_n:
            run_order = list(np.argsort(-self._seen, kind="stable"))
        order = [*range(g), *(g + i for i in run_order)]   # the short guards first: they prune most
        cases = (*self.guard_cases, *self.cases)
        alive = np.ones(len(pack), dtype=bool)          # no trip so far
        pruned = np.zeros(len(pack), dtype=bool)        # shown to cost more than `above`
        worst = np.zeros(len(pack))                     # the largest run cost so far
        lost = np.ones((len(cases) + 1, len(pack)))     # a run not made (after a trip) is lost
        costs = np.zeros((len(self.cases), len(pack)))
        screen = self.measure == "worst" and above < np.inf
        margin_from = 0
        pos = 0
        while pos < len(order):
            running = np.flatnonzero(alive & ~pruned)
            if running.size == 0:
                break
            if early and pos == g and margin_from == 0:
                alive[running] = stable_pack(self.margin_setups[:1], self.controller, pack[running],
                                             self.set.k1_margin, self.wave_runs)
                margin_from = 1
                continue
            if made is None:
                count = max(1, min(len(order) - pos, -(-self.wave_runs // running.size)))
                wave = order[pos:pos + count]
                batch, _ = run_jobs([(cases[i].setup, pack[a], cases[i].sig) for i in wave for a in running],
                                    self.controller, self.metric)
            else:
                wave = order[pos:pos + 1]
            for w, i in enumerate(wave):
                case = cases[i]
                idx = np.flatnonzero(alive & ~pruned)
                if idx.size == 0:
                    break
                if made is None:
                    at = w * running.size + np.searchsorted(running, idx)
                    b = Batch(*(a[at] for a in batch))
                else:
                    b = Batch(*(a[idx] for a in made[i]))
                ok = b.trips == TRIP_NONE
                lost[i, idx] = np.where(ok, 0.0, 1.0 - b.samples / case.sig.shape[1])
                if i >= g:
                    costs[i - g, idx] = np.where(ok, b.costs, 0.0)
                    worst[idx] = np.maximum(worst[idx], costs[i - g, idx])
                alive[idx[~ok]] = False
                if screen:
                    pruned |= alive & (worst > above)
            pos += len(wave)
        r = risk(costs, self.measure)
        tested = alive & ~pruned & (r < above)
        feasible = alive & ~pruned
        feasible[tested] = self.margin_kept(pack[tested], margin_from)
        if self.stable_setups and not self.set.stable_at_end:
            # lowest risk first, until three pass: the ones after cost at least those three (a
            # tie goes to the earlier vector, as in GWO's stable sort) and cannot lead; their
            # risk is returned unchecked
            order = np.flatnonzero(feasible & tested)
            order = order[np.argsort(r[order], kind="stable")]
            passed, at = 0, 0
            while at < order.size and passed < LEADERS:
                chunk = order[at:at + LEADERS - passed]
                ok = stable_runs(self.stable_setups, self.controller, pack[chunk], self.wave_runs)
                feasible[chunk[~ok]] = False
                passed += int(ok.sum())
                at += chunk.size
        lost[-1, feasible] = 0.0
        if np.any(feasible):
            self._seen += costs[:, feasible].sum(axis=1)
            self._seen_n += int(feasible.sum())
        out = np.where(feasible, r, self.infeasible_floor * (1.0 + lost.mean(axis=0)))
        return np.where(pruned, worst, out)

    def unstable_on(self, gains) -> str | None:
        """Where the set's stability plants find one gain vector unstable ("plant / scenario: why"),
        None where it is stable on all of them (the checks of stable_joint, stable_monte_carlo)."""
        if not self.stable_setups or stable_runs(self.stable_setups, self.controller, [gains], self.wave_runs)[0]:
            return None
        for setup, label in zip(self.stable_setups, self.stable_labels):
            why = stability(setup, self.controller, gains)
            if why is not None:
                return f"{label}: {why}"
        raise AssertionError("the batched stability check and the scan disagree")

    def feasible(self, cost: float) -> bool:
        return cost < self.infeasible_floor

    def corner_text(self) -> str:
        """Where the corners are and why (elsd/sim/corners.py describe), and the set's joint
        corners and Monte Carlo sample if it has them."""
        return describe(self.params, self.command, self.uncertainty) + beyond_corners_text(self.set)

    def provenance(self) -> RobustProvenance:
        return RobustProvenance(set=self.set.name, risk=self.measure, scenarios=self.set.scenarios,
                                corners=tuple(dict.fromkeys(c.corner for c in self.cases)),
                                k1_margin=self.set.k1_margin,
                                executor="local" if self.executor is None else self.executor.name)


LEADERS = 3         # GWO's alpha, beta, delta (elsd/tune/gwo.py N_LEADERS)


class LeaderScreen:
    """The cost GWO minimizes, screened: GWO keeps as leaders the three best costs it has seen
    (elsd/tune/gwo.py), and only they steer the pack, so a vector that is shown to cost more
    than the third best so far needs no exact cost. Each call passes that third best to the
    RobustCost as `above`; the leaders, the history and the result are the same as without the
    screen, in fewer runs (the runs after a vector's cost passes it, and the margin tests of
    vectors that could not lead, are not made)."""

    def __init__(self, cost: RobustCost, leaders: int = 3):
        self.cost, self.leaders = cost, leaders
        self.best = np.full(leaders, np.inf)

    def __call__(self, pack) -> np.ndarray:
        out = self.cost(pack, above=float(self.best[-1]))
        self.best = np.sort(np.concatenate((self.best, np.where(np.isnan(out), np.inf, out))))[:self.leaders]
        return out


def _single_threaded(parallel: bool) -> None:
    if not parallel:            # on a Dask worker: the cluster's processes own the cores
        import numba
        numba.set_num_threads(1)


def _case_batch(item, parallel: bool) -> Batch:
    """One case's runs for a pack, where an executor puts them (the signals are sampled there)."""
    setup, controller, pack, metric, _ = item
    _single_threaded(parallel)
    return simulate_batch(setup, controller, pack, metric)


def _margin_test(item, parallel: bool) -> np.ndarray:
    """The margin test of each gain vector of item's pack on each of its setups (one setup: a
    SimSetup; several: a tuple), stopping at a vector's first failure."""
    setups, controller, pack, k1_margin, *_ = item
    setups = (setups,) if isinstance(setups, SimSetup) else setups
    _single_threaded(parallel)
    return np.array([all(instability(s, controller, gains, k1_margin) is None for s in setups)
                     for gains in pack], dtype=bool)


def set_plants(params: PlantParams, scenario_set: ScenarioSet, command: str = ARMATURE_VOLTAGE,
               uncertainty: Mapping[str, float] | None = None) -> dict[str, PlantParams]:
    """{name: plant} of a set: its single corners, its joint corners, its Monte Carlo sample
    (ScenarioSet), the corners at `uncertainty`; ValueError naming an unknown corner."""
    every = corners(params, command=command, uncertainty=uncertainty)
    names = tuple(every) if scenario_set.corners is None else scenario_set.corners
    unknown = [n for n in names if n not in every]
    if unknown:
        raise ValueError(f"unknown plant corner(s) {', '.join(unknown)} (corners: {', '.join(every)})")
    plants = {n: every[n] for n in names}
    for s in scenario_set.joint:
        plants.update(joint_corners(params, s, command, uncertainty))
    mc = scenario_set.monte_carlo
    if mc is not None:
        plants.update(monte_carlo(params, mc.n, mc.seed, mc.spread, mc.distribution, command, uncertainty))
    return plants


def evaluate(params: PlantParams, gf: GainFile, scenario_set: str = DEFAULT_SET,
             uncertainty: Mapping[str, float] | None = None) -> dict:
    """Every run of the set for one gain file, with its own switches: {"runs": {scenario:
    {corner: tracking or trip}}, "guards": {scenario: ...}, "risk": {measure: value or None if a
    run tripped}, "gain_margin_k1": the margin scan's factor, "corners": where they are and why};
    the corners at `uncertainty` (RobustCost)."""
    cost = RobustCost(params, gf.controller, scenario_set, options=gf.options, dt=gf.period_s,
                      command=gf.command_quantity, uncertainty=uncertainty)
    # the margin reported is the minimum over every rated scenario, 10 s each (issue 19: the
    # 4 s 1 Hz run's 2.02 hid a PID unstable at K1 x 1.95 on the 10 Hz sine)
    margin = min_margin(rated_setups(cost.margin_setup), gf.controller, gf.gains)
    runs: dict = {}
    for c in (*cost.cases, *cost.guard_cases):
        run = simulate_fast(c.setup, gf.controller, gf.gains, sig=c.sig)
        runs.setdefault(c.scenario, {})[c.corner] = tracking(run, c.setup.dt)
    iaes = np.array([[runs[c.scenario][c.corner].get("iae", np.inf)] for c in cost.cases])
    ok = bool(np.all(np.isfinite(iaes)))
    return {"runs": {s: runs[s] for s in cost.set.scenarios},
            "guards": {s: runs[s]["nominal"] for s in cost.set.guards},
            "risk": {m: float(risk(iaes, m)[0]) if ok else None for m in RISKS},
            "gain_margin_k1": margin.minimum, "gain_margin_scenario": margin.scenario,
            "gain_margin_text": margin.text(),
            "corners": cost.corner_text()}


def _cell(entry: dict) -> str:
    return tripped_text(entry) if "tripped" in entry else f"{entry['iae']:.4g} / {entry['max_abs_error']:.4g}"


def report(params: PlantParams, files: dict[str, GainFile], scenario_set: str = DEFAULT_SET,
           uncertainty: Mapping[str, float] | None = None) -> str:
    """Markdown: per gain file, IAE / max |e| of every run of the set, the risks, the K1 margin
    and where the corners are (at `uncertainty`, RobustCost)."""
    text = []
    for label, gf in files.items():
        r = evaluate(params, gf, scenario_set, uncertainty)
        corner_names = list(next(iter(r["runs"].values())))
        rows = [[s, *(_cell(per[c]) for c in corner_names)] for s, per in r["runs"].items()]
        rows += [[f"{s} (guard)", _cell(e), *([""] * (len(corner_names) - 1))] for s, e in r["guards"].items()]
        risks = ", ".join(f"{m} {v:.4g}" if v is not None else f"{m} - (a run tripped)" for m, v in r["risk"].items())
        switches = f"compensation {gf.compensation}, observer {gf.observer}"
        gains = ", ".join(f"{k} = {v:.4g}" for k, v in gf.gains.items())
        text.append(f"## {label}: {gf.controller} ({switches}; {gains})\n\n"
                    f"IAE [N.m.s] / max |e| [N.m] per run; risk over the set's runs: {risks}; "
                    f"gain margin on K1 (the minimum over the rated scenarios, >= {MIN_DURATION_S:g} s each): "
                    f"{r['gain_margin_text']}\n\n"
                    f"Corners: {r['corners']}\n\n"
                    + markdown_table(["scenario", *corner_names], rows))
    return "\n".join(text)


def beyond_corners_text(scenario_set) -> str:
    """The plants a set adds to the single corners, as the corners line goes on ("; the 16 joint
    corners of ... at +-30 %; 8 Monte Carlo plants (...)"), or "" for none."""
    text = "".join(f"; the 16 joint corners of J_d, K_s, the drive's gain and J_a at +-{s * 100:g} %"
                   for s in scenario_set.joint)
    mc = scenario_set.monte_carlo
    if mc is not None:
        text += f"; {mc.n} Monte Carlo plants ({mc.distribution} within +-{mc.spread * 100:g} %, seed {mc.seed})"
    return text


def corners_at(params: PlantParams, uncertainty: Mapping[str, float], where,
               command: str = ARMATURE_VOLTAGE, scenario_set=None) -> str:
    """describe() of the corners at a parameter file's uncertainty, and the joint corners and
    Monte Carlo plants of `scenario_set` if given; ConfigError naming the file (`where`) and the
    field when a std cannot make a corner (the CLIs check it before any run)."""
    from elsd.schema import ConfigError

    try:
        return describe(params, command, uncertainty) + ("" if scenario_set is None else
                                                         beyond_corners_text(scenario_set))
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    """python -m elsd.tune.robust GAIN_FILE... : the report of each file over the robust set."""
    import argparse
    import sys

    from elsd.gains import load_gain_file
    from elsd.schema import ConfigError
    from plant_emulator.params import load_params, load_uncertainty

    ap = argparse.ArgumentParser(prog="python -m elsd.tune.robust", description=main.__doc__)
    ap.add_argument("gain_files", nargs="+", type=str)
    ap.add_argument("--set", dest="scenario_set", choices=tuple(SCENARIO_SETS), default=DEFAULT_SET)
    ap.add_argument("--params", default=None, help="plant parameter file (YAML); the corners of "
                    "an entry with a std sit at 3 sigma of it (docs/model.md §15)")
    args = ap.parse_args(argv)
    try:
        params = load_params(args.params)
        uncertainty = load_uncertainty(args.params)
        files = {path: load_gain_file(path) for path in args.gain_files}
        for gf in files.values():
            corners_at(params, uncertainty, args.params, gf.command_quantity)
    except ConfigError as exc:
        print(f"python -m elsd.tune.robust: error: {exc}", file=sys.stderr)
        return 2
    print(report(params, files, args.scenario_set, uncertainty))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

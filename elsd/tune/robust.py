"""Robust tuning: one cost for a gain vector over a scenario set x plant corners.

Every scenario of the set runs on every corner plant (the nominal plant is one of them) with the
controller built on the *nominal* loading model, as on the bench, where the controller does not
know which plant it drives. The runs' costs (IAE by default) are reduced to one number by a
declared risk measure (`RISKS`):

- worst:      the largest run cost (min-max tuning);
- mean+2std:  mean + 2 standard deviations (population) over the runs.

A run that trips a protection or diverges makes the gain vector infeasible (+inf) under either
measure: GWO never follows it. The stability-margin constraint (gain margin >= k1_margin on
K1 = K_s K_d / (N J_d)) is one more run per gain vector, the set's margin scenario on the nominal
plant with K1 multiplied by k1_margin, which must not trip; its cost does not enter the risk
(docs/model.md, "Robust tuning", has the measurement behind this choice).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from elsd.control import ControlOptions
from elsd.gains import RobustProvenance
from elsd.sim import engine
from elsd.sim.engine import SimSetup
from elsd.sim.scenario import get_scenario
from plant_emulator.params import PlantParams

NOMINAL = "nominal"


def _worst(costs: np.ndarray) -> np.ndarray:
    return costs.max(axis=0)


def _mean_plus_2std(costs: np.ndarray) -> np.ndarray:
    return costs.mean(axis=0) + 2.0 * costs.std(axis=0)


# keys: elsd.gains.RISK_MEASURES, the names a gain file may hold
RISKS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"worst": _worst, "mean+2std": _mean_plus_2std}


def risk(costs: np.ndarray, measure: str) -> np.ndarray:
    """Risk of each column of costs (runs x gain vectors); +inf where any run is infeasible."""
    costs = np.asarray(costs, dtype=np.float64)
    feasible = np.all(np.isfinite(costs), axis=0)
    out = np.full(costs.shape[1], np.inf)
    if feasible.any():
        out[feasible] = RISKS[measure](costs[:, feasible])
    return out


@dataclass(frozen=True)
class ScenarioSet:
    """scenarios x corners are the runs the risk is taken over; margin_scenario runs once more on
    the nominal plant with K1 x k1_margin and must not trip. duration_s: None runs each scenario
    for its own duration, a number shortens them all (quick tunes, tests)."""

    name: str
    description: str
    scenarios: tuple[str, ...]
    corners: tuple[str, ...]
    margin_scenario: str
    k1_margin: float = 2.0
    duration_s: float | None = None


SCENARIO_SETS = {
    "robust": ScenarioSet(
        "robust", "rated 1, 5, 10 Hz sines and the rated chirp on the nominal plant and its corners",
        ("rated-sine-1hz", "rated-sine-5hz", "rated-sine-10hz", "rated-chirp"),
        (NOMINAL,), margin_scenario="rated-sine-1hz"),
}
DEFAULT_SET = "robust"
DEFAULT_RISK = "worst"


def corner_plants(params: PlantParams, names: tuple[str, ...]) -> dict[str, PlantParams]:
    """SEAM (wt-prot): the plant of each named corner of `params`."""
    if names != (NOMINAL,):
        raise ValueError(f"unknown corners {names}")
    return {NOMINAL: params}


def k1_scaled(params: PlantParams, factor: float) -> PlantParams:
    """SEAM (wt-prot): the plant with K1 multiplied by factor (K_d enters K1 only)."""
    return dataclasses.replace(params, K_d=params.K_d * factor)


def run_costs(setup: SimSetup, plant: PlantParams, controller: str, pack: np.ndarray,
              metric: str, sig: np.ndarray) -> np.ndarray:
    """SEAM (wt-prot): cost of each gain vector on `plant`, the controller built on setup.params'
    model; +inf for a run that trips or diverges."""
    coefs = np.stack([setup.coefficients(controller, g) for g in pack])
    return engine._batch(setup.kind(controller), coefs, plant.vector(), setup.scenario.flags, sig,
                         setup.dt, setup.n_sub, engine.METRICS[metric])


@dataclass(frozen=True)
class Case:
    scenario: str
    corner: str
    setup: SimSetup
    plant: PlantParams
    sig: np.ndarray


class RobustCost:
    """cost(pack) -> risk per gain vector, the function GWO minimizes (pack: agents x gains)."""

    def __init__(self, params: PlantParams, controller: str, scenario_set: str | ScenarioSet = DEFAULT_SET,
                 measure: str = DEFAULT_RISK, metric: str = "iae", dt: float = 1e-3,
                 options: ControlOptions = ControlOptions()):
        if isinstance(scenario_set, str):
            if scenario_set not in SCENARIO_SETS:
                raise ValueError(f"scenario set must be one of {', '.join(SCENARIO_SETS)}, got {scenario_set!r}")
            scenario_set = SCENARIO_SETS[scenario_set]
        if measure not in RISKS:
            raise ValueError(f"risk measure must be one of {', '.join(RISKS)}, got {measure!r}")
        self.set, self.measure, self.metric, self.controller = scenario_set, measure, metric, controller
        self.params, self.dt, self.options = params, dt, options
        plants = corner_plants(params, scenario_set.corners)
        self.cases = [self._case(name, corner, plant)
                      for name in scenario_set.scenarios for corner, plant in plants.items()]
        self.margin_case = self._case(scenario_set.margin_scenario, f"K1 x {scenario_set.k1_margin:g}",
                                      k1_scaled(params, scenario_set.k1_margin))

    def _case(self, scenario: str, corner: str, plant: PlantParams) -> Case:
        sc = get_scenario(scenario)
        if self.set.duration_s is not None:
            sc = sc.with_(duration_s=self.set.duration_s)
        setup = SimSetup(sc, self.params, self.dt, options=self.options)
        return Case(scenario, corner, setup, plant, sc.signals(self.dt, plant))

    def runs(self, pack) -> np.ndarray:
        """Cost of every run (cases x gain vectors), in self.cases' order."""
        pack = np.atleast_2d(pack)
        return np.stack([run_costs(c.setup, c.plant, self.controller, pack, self.metric, c.sig)
                         for c in self.cases])

    def margin_kept(self, pack) -> np.ndarray:
        c = self.margin_case
        return np.isfinite(run_costs(c.setup, c.plant, self.controller, np.atleast_2d(pack), self.metric, c.sig))

    def __call__(self, pack) -> np.ndarray:
        return np.where(self.margin_kept(pack), risk(self.runs(pack), self.measure), np.inf)

    def provenance(self) -> RobustProvenance:
        return RobustProvenance(set=self.set.name, risk=self.measure, scenarios=self.set.scenarios,
                                corners=self.set.corners, k1_margin=self.set.k1_margin)

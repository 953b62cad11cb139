"""Grey Wolf Optimizer: the paper's benchmarks, the update equations, and the contract of `minimize`."""
from __future__ import annotations

import numpy as np
import pytest

from elsd.tune.gwo import N_LEADERS, minimize

SEEDS = range(5)


def sphere(x):  # F1
    return np.sum(x**2, axis=1)


def schwefel_2_22(x):  # F2
    return np.sum(np.abs(x), axis=1) + np.prod(np.abs(x), axis=1)


def rastrigin(x):  # F9
    return np.sum(x**2 - 10.0 * np.cos(2.0 * np.pi * x) + 10.0, axis=1)


def ackley(x):  # F10
    n = x.shape[1]
    return (-20.0 * np.exp(-0.2 * np.sqrt(np.sum(x**2, axis=1) / n))
            - np.exp(np.sum(np.cos(2.0 * np.pi * x), axis=1) / n) + 20.0 + np.e)


def box(bound, dim=30):
    return [-bound] * dim, [bound] * dim


def mean_best(fun, bound, agents=30, iterations=500):
    lb, ub = box(bound)
    return np.mean([minimize(fun, lb, ub, agents, iterations, seed=s).cost for s in SEEDS])


# Paper (Table 2, 30 agents x 500 iterations, 30 runs): F1 6.59e-28, F2 7.18e-17, F9 0.311,
# F10 1.06e-13. Measured here over 30 seeds: F1 4.1e-31, F2 9.0e-19, F9 7.1 (max 25), F10 3.5e-14.
# Keeping the three best seen so far (the paper's text) converges faster on the unimodal
# functions than the authors' code, whose beta/delta are not demoted when alpha improves;
# a transcription of that code reproduces the paper's F1, F2 and F10 figures.
# The thresholds fail for a constant a = 1, an increasing a, or C fixed at 1 (F10 > 2, F9 > 100);
# a constant a = 2 or missing clipping score as well here, so other tests below catch those.
@pytest.mark.parametrize(
    "fun, bound, threshold",
    [(sphere, 100.0, 1e-25), (schwefel_2_22, 10.0, 1e-15), (ackley, 32.0, 1e-12), (rastrigin, 5.12, 30.0)],
    ids=["F1_sphere", "F2_schwefel_2_22", "F10_ackley", "F9_rastrigin"],
)
def test_reaches_the_papers_order_on_its_30d_benchmarks(fun, bound, threshold):
    assert mean_best(fun, bound) < threshold


def test_finds_an_optimum_away_from_the_origin():
    # GWO is biased toward the origin, where all of the paper's optima lie; bugs that pull the
    # pack to 0 (beta/delta left at their zero initial position, one r per wolf instead of per
    # dimension) pass the benchmarks above but score > 300 here, a constant a = 2 scores 10.
    # Measured over these seeds: mean 0.74, max 2.3.
    centre = np.array([-50.0, -25.0, 0.0, 25.0, 50.0])
    results = [minimize(lambda x: np.sum((x - centre) ** 2, axis=1), *box(100.0, dim=5), 30, 200, seed=s)
               for s in range(10)]
    assert np.mean([r.cost for r in results]) < 5.0


class Recorder:
    """A cost function that keeps every pack it was given and the costs it returned."""

    def __init__(self, fun):
        self.fun = fun
        self.packs: list[np.ndarray] = []
        self.costs: list[np.ndarray] = []

    def __call__(self, x):
        cost = self.fun(x)
        self.packs.append(x.copy())
        self.costs.append(cost)
        return cost


def paper_move(pack, leaders, a, r1, r2, lb, ub):
    """Eqs. 3.3-3.7 of the paper written out wolf by wolf, dimension by dimension."""
    moved = np.empty_like(pack)
    for i in range(pack.shape[0]):
        for j in range(pack.shape[1]):
            estimates = []
            for k in range(N_LEADERS):
                A = 2.0 * a * r1[k, i, j] - a
                C = 2.0 * r2[k, i, j]
                D = abs(C * leaders[k, j] - pack[i, j])
                estimates.append(leaders[k, j] - A * D)
            moved[i, j] = min(max((estimates[0] + estimates[1] + estimates[2]) / 3.0, lb[j]), ub[j])
    return moved


def test_every_move_follows_the_paper_with_the_three_best_positions_seen_so_far():
    agents, iterations, seed = 6, 8, 3
    lb, ub = np.array([-5.12, -2.0, 0.0]), np.array([5.12, 3.0, 1.0])
    recorder = Recorder(rastrigin)
    minimize(recorder, lb, ub, agents, iterations, seed=seed)

    # random draws in the order minimize makes them: initial pack, then r1 and r2 per move
    rng = np.random.default_rng(seed)
    np.testing.assert_array_equal(recorder.packs[0], lb + rng.random((agents, 3)) * (ub - lb))
    kept_an_old_leader = False
    for t in range(iterations - 1):
        seen = np.concatenate(recorder.packs[: t + 1])
        seen_cost = np.concatenate(recorder.costs[: t + 1])
        leaders = seen[np.argsort(seen_cost, kind="stable")[:N_LEADERS]]
        best_of_pack = recorder.packs[t][np.argsort(recorder.costs[t], kind="stable")[:N_LEADERS]]
        kept_an_old_leader |= not np.array_equal(leaders, best_of_pack)
        r1 = rng.random((N_LEADERS, agents, 3))
        r2 = rng.random((N_LEADERS, agents, 3))
        expected = paper_move(recorder.packs[t], leaders, 2.0 * (1.0 - t / iterations), r1, r2, lb, ub)
        np.testing.assert_allclose(recorder.packs[t + 1], expected, rtol=1e-12, atol=1e-15)
    assert kept_an_old_leader, "the run never exercised leaders kept from an earlier iteration"


def test_same_seed_gives_the_same_result_and_another_seed_does_not():
    first, again, other = (minimize(rastrigin, *box(5.12, dim=4), 10, 30, seed=s) for s in (7, 7, 8))
    np.testing.assert_array_equal(first.x, again.x)
    np.testing.assert_array_equal(first.history, again.history)
    assert first.cost == again.cost
    assert not np.array_equal(first.x, other.x)


def test_history_is_the_non_increasing_best_cost_per_iteration():
    # Rastrigin: a pack that forgot its leaders would get worse at some iteration.
    result = minimize(rastrigin, *box(5.12), 30, 100, seed=0)
    assert result.history.shape == (100,)
    assert np.all(np.diff(result.history) <= 0.0)
    assert result.history[-1] == result.cost


def test_result_is_the_best_position_evaluated():
    recorder = Recorder(ackley)
    result = minimize(recorder, *box(32.0, dim=3), 8, 25, seed=1)
    costs = np.concatenate(recorder.costs)
    best = np.argmin(costs)
    assert result.cost == costs[best]
    np.testing.assert_array_equal(result.x, np.concatenate(recorder.packs)[best])


def test_evaluates_the_whole_pack_once_per_iteration():
    recorder = Recorder(sphere)
    result = minimize(recorder, *box(1.0, dim=4), 7, 13, seed=0)
    assert result.evaluations == 7 * 13
    assert len(recorder.packs) == 13
    assert all(pack.shape == (7, 4) for pack in recorder.packs)


@pytest.mark.parametrize(
    "fun, lb, ub",
    [
        (sphere, [-100.0] * 30, [100.0] * 30),
        # the minimum is the corner lb: unclipped wolves would overshoot it
        (lambda x: np.sum(x, axis=1), [1.0, -3.0, 10.0], [2.0, -2.5, 20.0]),
    ],
    ids=["F1_sphere", "downhill_to_lb"],
)
def test_positions_never_leave_the_bounds(fun, lb, ub):
    recorder = Recorder(fun)
    minimize(recorder, lb, ub, 20, 100, seed=0)
    packs = np.stack(recorder.packs)
    assert np.all(packs >= np.array(lb)) and np.all(packs <= np.array(ub))


def test_a_minimum_on_the_boundary_is_reached_exactly():
    lb = np.array([1.0, -3.0, 10.0])
    result = minimize(lambda x: np.sum(x, axis=1), lb, [2.0, -2.5, 20.0], 20, 50, seed=0)
    np.testing.assert_array_equal(result.x, lb)


def test_nan_cost_counts_as_infinitely_bad():
    def sphere_undefined_for_positive_x0(x):
        return np.where(x[:, 0] > 0.0, np.nan, sphere(x))

    result = minimize(sphere_undefined_for_positive_x0, *box(10.0, dim=3), 20, 50, seed=0)
    assert np.isfinite(result.cost) and np.all(np.isfinite(result.history))
    assert result.x[0] <= 0.0


def test_a_pack_with_only_nan_costs_reports_infinity():
    result = minimize(lambda x: np.full(len(x), np.nan), *box(1.0, dim=2), 5, 3, seed=0)
    assert result.cost == np.inf and np.all(result.history == np.inf)


def test_callback_gets_each_iteration_and_its_best_cost():
    calls = []
    result = minimize(sphere, *box(1.0, dim=2), 5, 9, seed=0, callback=lambda t, c: calls.append((t, c)))
    assert calls == [(t, result.history[t]) for t in range(9)]


def test_the_pack_given_to_fun_is_read_only():
    def tampering(x):
        x[:] = 0.0
        return sphere(x)

    with pytest.raises(ValueError, match="read-only"):
        minimize(tampering, *box(1.0, dim=2), 5, 3, seed=0)


def test_result_arrays_are_read_only():
    result = minimize(sphere, *box(1.0, dim=2), 5, 3, seed=0)
    assert not result.x.flags.writeable and not result.history.flags.writeable


@pytest.mark.parametrize(
    "kwargs, argument",
    [
        (dict(lb=[0.0, 1.0], ub=[1.0, 1.0]), "lb"),
        (dict(lb=[2.0, 0.0], ub=[1.0, 1.0]), "lb"),
        (dict(lb=0.0, ub=1.0), "lb"),
        (dict(lb=[], ub=[]), "lb"),
        (dict(lb=[[0.0, 0.0]], ub=[[1.0, 1.0]]), "lb"),
        (dict(lb=[0.0, "x"]), "lb"),
        (dict(lb=[0.0, 0.0], ub=[1.0, 1.0, 1.0]), "lb and ub"),
        (dict(lb=[0.0, -np.inf]), "lb"),
        (dict(ub=[1.0, np.nan]), "ub"),
        (dict(agents=2), "agents"),
        (dict(agents=3.0), "agents"),
        (dict(agents=True), "agents"),
        (dict(iterations=0), "iterations"),
        (dict(iterations=None), "iterations"),
        (dict(fun=lambda x: np.zeros(len(x) + 1)), "fun"),
        (dict(fun=lambda x: np.zeros((len(x), 1))), "fun"),
        (dict(fun=lambda x: 0.0), "fun"),
    ],
)
def test_rejects_a_bad_argument_naming_it(kwargs, argument):
    call = dict(fun=sphere, lb=[0.0, 0.0], ub=[1.0, 1.0], agents=5, iterations=3, seed=0) | kwargs
    with pytest.raises(ValueError, match=rf"^{argument} "):
        minimize(**call)

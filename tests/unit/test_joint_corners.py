"""Joint corners and the seeded Monte Carlo sample (issue 19): J_d, K_s, the drive's gain and J_a
moved together, at the parameter file's uncertainty where it gives one."""
import itertools

import numpy as np
import pytest

from elsd.sim.corners import (SIGMAS, corners, joint_corners, joint_spreads, k1_factor, monte_carlo,
                              spreads)
from plant_emulator.params import MOTOR_TORQUE, load_params

P = load_params()
FIELDS = ("J_d", "K_s", "K_d", "J_a")


def factors(plant, fields=FIELDS):
    return tuple(round(getattr(plant, f) / getattr(P, f), 12) for f in fields)


@pytest.mark.parametrize("s,k1_range", [(0.2, (0.8 ** 2 / 1.2, 1.2 ** 2 / 0.8)), (0.3, (0.7 ** 2 / 1.3, 1.3 ** 2 / 0.7))])
def test_the_joint_corners_are_the_16_vertices_of_the_box_and_span_the_issues_k1_range(s, k1_range):
    cs = joint_corners(P, s)
    assert len(cs) == 16
    expected = set(itertools.product((round(1 - s, 12), round(1 + s, 12)), repeat=4))
    assert {factors(p) for p in cs.values()} == expected
    # the names say where each plant is; the other fields are the nominal plant's
    name, first = next(iter(cs.items()))
    assert name == f"J_d x{1 - s:g} K_s x{1 - s:g} K_d x{1 - s:g} J_a x{1 - s:g}"
    assert first.B_d == P.B_d and first.N == P.N and first.U_d_max == P.U_d_max
    k1 = [k1_factor(P, p) for p in cs.values()]
    assert min(k1) == pytest.approx(k1_range[0]) and max(k1) == pytest.approx(k1_range[1])
    assert (round(min(k1), 2), round(max(k1), 2)) in {(0.53, 1.8), (0.38, 2.41)}     # the issue's figures


def test_the_single_corners_are_unchanged_by_the_joint_ones():
    assert list(corners(P)) == ["nominal", "J_d x0.7", "J_d x1.3", "K_s x0.7", "K_s x1.3", "K_d x0.7",
                                "K_d x1.3", "J_a x1.3"]


def test_a_torque_drive_moves_its_torque_gain_in_the_joint_corners():
    cs = joint_corners(P, 0.2, command=MOTOR_TORQUE)
    assert all(" torque_gain x" in n and " K_d " not in n for n in cs)
    assert {p.K_d for p in cs.values()} == {P.K_d}
    assert max(k1_factor(P, p, MOTOR_TORQUE) for p in cs.values()) == pytest.approx(1.8)


def test_an_identified_field_keeps_its_spread_in_the_joint_box_and_j_a_keeps_s():
    unc = {"J_d": 0.03 * P.J_d, "K_s": 0.001 * P.K_s, "J_a": 1e-9}
    sp = joint_spreads(P, 0.2, uncertainty=unc)
    assert sp == pytest.approx({"J_d": SIGMAS * 0.03, "K_s": 0.05, "K_d": 0.2, "J_a": 0.2})
    assert sp["J_d"] == pytest.approx(spreads(P, uncertainty=unc)["J_d"])
    assert {factors(p)[0] for p in joint_corners(P, 0.2, uncertainty=unc).values()} == {0.91, 1.09}
    assert all(0.95 - 1e-12 <= factors(p)[1] <= 1.05 + 1e-12
               for p in monte_carlo(P, 50, 3, 0.3, uncertainty=unc).values())


@pytest.mark.parametrize("distribution", ["uniform", "normal"])
def test_the_monte_carlo_sample_is_reproducible_from_its_seed_and_stays_in_the_box(distribution):
    a = monte_carlo(P, 40, 7, 0.3, distribution)
    assert list(a) == [f"mc7-{i}" for i in range(40)]
    assert a == monte_carlo(P, 40, 7, 0.3, distribution)                     # the same seed, the same plants
    assert list(monte_carlo(P, 5, 7, 0.3, distribution).values()) == list(a.values())[:5]
    other = monte_carlo(P, 40, 8, 0.3, distribution)
    assert [factors(p) for p in other.values()] != [factors(p) for p in a.values()]
    f = np.array([factors(p) for p in a.values()])
    assert np.all(np.abs(f - 1.0) <= 0.3 + 1e-12)
    assert np.all(f.std(axis=0) > 0.03)                 # every field moves, independently
    assert abs(np.corrcoef(f.T)[0, 1]) < 0.5
    if distribution == "uniform":                       # spread over the box, not bunched at the centre
        assert np.all(np.abs(f - 1.0).max(axis=0) > 0.25)


@pytest.mark.parametrize("kwargs,message", [
    ({"n": 0, "seed": 1}, "sample size"), ({"n": 2.5, "seed": 1}, "sample size"),
    ({"n": 3, "seed": -1}, "seed"), ({"n": 3, "seed": 1, "distribution": "cauchy"}, "distribution"),
    ({"n": 3, "seed": 1, "s": 1.0}, "joint spread"),
])
def test_a_bad_monte_carlo_request_is_refused_naming_what(kwargs, message):
    with pytest.raises(ValueError, match=message):
        monte_carlo(P, **kwargs)


def test_a_drive_gain_corner_is_a_motor_with_another_torque_constant():
    # its current ratings hold, so its torque ratings move with the gain: the DBC drive's command
    # limit (T_m_max / K_d, the current limit) stays 17.5 V and its continuous torque is x f
    for name, f in (("K_d x0.7", 0.7), ("K_d x1.3", 1.3)):
        c = corners(P)[name]
        assert (c.T_m_nominal, c.T_m_max) == pytest.approx((P.T_m_nominal * f, P.T_m_max * f))
        assert c.command_limit() == pytest.approx(P.command_limit()) == pytest.approx(17.5)
    for p in joint_corners(P, 0.2).values():
        assert p.T_m_nominal / P.T_m_nominal == pytest.approx(p.K_d / P.K_d)
    for p in monte_carlo(P, 5, seed=3).values():
        assert p.T_m_max / P.T_m_max == pytest.approx(p.K_d / P.K_d)
    # the other fields' corners leave the ratings alone
    assert all((c.T_m_nominal, c.T_m_max) == (P.T_m_nominal, P.T_m_max)
               for n, c in corners(P).items() if not n.startswith("K_d"))
    # a torque drive's target is its current already: the clamp on it (T_m_max) holds
    t = corners(P, command=MOTOR_TORQUE)["torque_gain x0.7"]
    assert t.T_m_nominal == pytest.approx(0.7 * P.T_m_nominal) and t.T_m_max == P.T_m_max
    assert t.command_limit(MOTOR_TORQUE) == P.command_limit(MOTOR_TORQUE)

"""Figures docs/model.md quotes, computed and checked: the integrator's convergence order (§3),
the linearized modes with the actuator's position loop (§4), what the unpowered bench does at
high frequency (§4), and the STSMC's perturbation-derivative condition (§7).
Run with -s to see the figures: python -m pytest -q -s tests/unit/test_numerics.py"""
import math

import numpy as np
import pytest

from elsd.gains import default_gain_path, load_gain_file
from elsd.metrics import sine_fit, whole_periods
from elsd.reference import Sine
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import RATED_AMPLITUDE_RAD, get_scenario
from plant_emulator.model import _derivatives
from plant_emulator.params import load_params

P = load_params()


def max_errors(friction: bool, substeps=(5, 10, 20, 40, 80), reference=1280):
    """max |T_h - T_ref| over 1 s of the open-loop 5 Hz run, h = 1 ms / n."""
    scenario = get_scenario("rated-extra-5hz").with_(duration_s=1.0, friction=friction)
    ref = simulate_fast(SimSetup(scenario, P, substep_s=1e-3 / reference), None).torque
    return [float(np.max(np.abs(simulate_fast(SimSetup(scenario, P, substep_s=1e-3 / n), None).torque - ref)))
            for n in substeps]


@pytest.mark.parametrize("friction, order", [(True, 1), (False, 4)])
def test_halving_the_substep_shows_the_integrators_order(friction, order):
    """RK4 on the mechanics with the LuGre friction held over each substep: first order overall
    with friction on, fourth order with it off."""
    errors = max_errors(friction)
    ratios = [a / b for a, b in zip(errors, errors[1:])]
    print(f"\nfriction {'on' if friction else 'off'}: max |dT| at h = 200, 100, 50, 25, 12.5 us: "
          + ", ".join(f"{e:.3g}" for e in errors) + " N.m; ratios " + ", ".join(f"{r:.2f}" for r in ratios))
    for r in ratios:
        assert 2 ** order * 0.85 < r < 2 ** order * 1.25


def linearized(u_d=0.0):
    """Jacobian of the plant (friction and limits off, inputs zero) over th_m, w_m, th_a, w_a, i_a."""
    p = P.vector()

    def f(x):
        return np.array(_derivatives(x[0], x[1], x[2], x[3], x[4], u_d, 0.0, 0.0, 0.0, 0.0, p, 0))
    a = np.zeros((5, 5))
    for j in range(5):
        e = np.zeros(5)
        e[j] = 1e-6
        a[:, j] = (f(e) - f(-e)) / 2e-6
    return a


def test_the_position_loop_damps_the_two_inertia_mode_away():
    poles = sorted(np.linalg.eigvals(linearized()), key=abs)
    wn = [abs(s) / (2 * math.pi) for s in poles]
    zeta = [-s.real / abs(s) for s in poles]
    print("\nmodes with the position loop on, motor unpowered: "
          + ", ".join(f"{w:.4g} Hz zeta {z:.3g}" for w, z in zip(wn[::2], zeta[::2])))
    free = math.sqrt(P.K_s * (1 / P.J_a + 1 / (P.J_d * P.N ** 2))) / (2 * math.pi)
    spring = math.sqrt(P.K_s / (P.J_d * P.N ** 2)) / (2 * math.pi)
    print(f"free two-inertia mode {free:.4g} Hz; reflected motor on the shaft spring {spring:.4g} Hz")
    assert wn[0] == pytest.approx(1.108, abs=0.002) and zeta[0] == pytest.approx(0.748, abs=0.002)
    assert wn[2] == pytest.approx(1.750, abs=0.002) and zeta[2] == pytest.approx(0.493, abs=0.002)
    assert poles[4].imag == 0.0 and wn[4] == pytest.approx(316.1, abs=0.2)
    assert free == pytest.approx(25.28, abs=0.01) and spring == pytest.approx(2.430, abs=0.001)


def test_above_the_motor_side_mode_the_actuator_works_against_the_shaft_spring():
    """U_d = 0: at 10 Hz the unpowered motor barely moves, the actuator reaches most of its
    amplitude, and the shaft torque is the spring's, K_s theta_a."""
    rows = {}
    for f in (1.0, 2.0, 5.0, 10.0):
        scenario = get_scenario("rated-extra-1hz").with_(actuator=Sine(RATED_AMPLITUDE_RAD, f, ramp_s=0.5),
                                                         duration_s=4.0, disturbance=False)
        run = simulate_fast(SimSetup(scenario, P), None)
        w = whole_periods(run.t.size, 1e-3, f, 2.0)
        amp, _ = sine_fit(run.t[w], run.trace[3][w], f)
        motor, _ = sine_fit(run.t[w], run.trace[4][w], f)
        rows[f] = (amp, motor / (P.N * 2 * math.pi * f * amp), float(np.max(np.abs(run.torque[w]))))
    print("\nU_d = 0: f: theta_a amplitude, motor speed / what following needs, peak T: "
          + "; ".join(f"{f:g} Hz: {a:.3f} rad, {m:.3f}, {t:.0f} N.m" for f, (a, m, t) in rows.items()))
    amp, motor, torque = rows[10.0]
    assert amp == pytest.approx(0.48, abs=0.005) and motor < 0.06
    assert torque == pytest.approx(P.K_s * amp, rel=0.06)
    assert rows[2.0][0] < 0.5 * RATED_AMPLITUDE_RAD          # the dip at the coupled modes


def test_the_stsmc_integral_gain_against_the_motion_perturbations_derivative():
    """Super-twisting on s' = -K1 U_co + Gamma + Psi converges only if K1 Y2 exceeds |d/dt
    (Gamma + Psi)|. Gamma = K4 theta_a'' + K5 theta_a' for theta_a = A sin(w t): its derivative's
    amplitude is A w^2 sqrt((K4 w)^2 + K5^2), checked against the reference generator's samples."""
    K1, _, _, K4, K5, _ = P.loading_model()
    y2 = load_gain_file(default_gain_path("stsmc_gwo")).gains["Y2"]
    print(f"\nK1 Y2 = {K1 * y2:.3g} N.m/s^3 (shipped stsmc_gwo Y2 = {y2:.4g} V/s)")
    for f in (1.0, 5.0, 10.0):
        w = 2 * math.pi * f
        amplitude = RATED_AMPLITUDE_RAD * w * w * math.hypot(K4 * w, K5)
        t = np.arange(0.0, 1.0, 1e-5)
        _, dth, ddth = Sine(RATED_AMPLITUDE_RAD, f).sample(t)
        dgamma = K4 * np.gradient(ddth, t) + K5 * ddth
        assert np.max(np.abs(dgamma[5:-5])) == pytest.approx(amplitude, rel=1e-3)
        print(f"{f:g} Hz: |dGamma/dt| = {amplitude:.3g} N.m/s^3 = {amplitude / (K1 * y2):.3g} x K1 Y2")

"""The plant model: sign convention, conservation laws, LuGre steady state and bounds,
static-load equilibrium, and agreement with the loading model K1..K6 of thesis eq. 3.21."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from plant_emulator.model import (
    FRICTION, LIMITS, X_INT_A, X_OMEGA_A, X_OMEGA_M, X_THETA_A, X_THETA_M, X_Z,
    Plant, _derivatives, lugre_stribeck, lugre_update,
)
from plant_emulator.params import load_params

P = load_params()


def lossless(**changes):
    """No damping, no actuator PID: a free two-inertia system coupled by the shaft."""
    return dataclasses.replace(P, B_d=0.0, B_a=0.0, Kp=0.0, Ki=0.0, Kd=0.0, **changes)


def twisted_plant(params, twist_rad=1e-3):
    plant = Plant(params, substep_s=1e-5, flags=0)
    plant.x[X_THETA_M] = params.N * twist_rad     # theta_m / N - theta_a = twist
    return plant


def test_positive_shaft_torque_accelerates_actuator_forward_and_brakes_motor():
    plant = twisted_plant(lossless())
    assert plant.torque == pytest.approx(P.K_s * 1e-3)
    plant.advance(0.0, 0.0, 0.0, 0.0, 1e-4)
    assert plant.x[X_OMEGA_A] > 0.0
    assert plant.x[X_OMEGA_M] < 0.0


def test_free_shaft_conserves_reflected_angular_momentum():
    # Newton's third law across shaft and reducer: d/dt(N J_d w_m) = -T, d/dt(J_a w_a) = +T.
    params = lossless()
    plant = twisted_plant(params)
    momentum = []
    for _ in range(200):
        plant.advance(0.0, 0.0, 0.0, 0.0, 1e-3)
        momentum.append(params.N * params.J_d * plant.x[X_OMEGA_M] + params.J_a * plant.x[X_OMEGA_A])
    assert np.max(np.abs(momentum)) < 1e-12


def test_free_shaft_conserves_energy():
    params = lossless()
    plant = twisted_plant(params)

    def energy(x):
        twist = x[X_THETA_M] / params.N - x[X_THETA_A]
        return (0.5 * params.J_d * x[X_OMEGA_M] ** 2 + 0.5 * params.J_a * x[X_OMEGA_A] ** 2
                + 0.5 * params.K_s * twist ** 2)

    e0 = energy(plant.x)
    drift = []
    for _ in range(1000):
        plant.advance(0.0, 0.0, 0.0, 0.0, 1e-3)
        drift.append(abs(energy(plant.x) - e0) / e0)
    assert max(drift) < 1e-6


def test_static_load_equilibrium_without_friction():
    # Constant U_d against the position-controlled actuator: T -> N K_d U_d, theta_a -> 0
    # (the actuator's integrator takes the load), theta_m = N T / K_s.
    plant = Plant(P, flags=0)
    u_d = 0.1
    for _ in range(30000):
        plant.advance(u_d, 0.0, 0.0, 0.0, 1e-3)
    expected = P.N * P.K_d * u_d
    assert plant.torque == pytest.approx(expected, rel=1e-6)
    assert abs(plant.x[X_THETA_A]) < 1e-6
    assert plant.x[X_THETA_M] == pytest.approx(P.N * expected / P.K_s, rel=1e-6)
    assert P.K_a * P.Ki * plant.x[X_INT_A] == pytest.approx(-expected, rel=1e-6)


def test_static_load_equilibrium_with_stuck_friction_is_within_breakaway():
    # With LuGre on, the stuck bristles carry part of the motor torque: at rest,
    # K_d U_d - T/N = sigma0 z with |sigma0 z| <= F_s.
    plant = Plant(P, flags=FRICTION)
    u_d = 0.1
    for _ in range(30000):
        plant.advance(u_d, 0.0, 0.0, 0.0, 1e-3)
    assert abs(plant.x[X_OMEGA_M]) < 1e-6
    stuck = P.K_d * u_d - plant.torque / P.N
    assert stuck == pytest.approx(P.sigma0 * plant.x[X_Z], abs=1e-6)
    assert abs(stuck) <= P.F_s


def test_plant_matches_loading_model_of_eq_3_21():
    # T'' = K1 U - K2 T' - K3 T - K4 theta_a'' - K5 theta_a' - K6 T_f at an arbitrary state.
    K1, K2, K3, K4, K5, K6 = P.loading_model()
    p = P.vector()
    rng = np.random.default_rng(4)
    for _ in range(20):
        th_m, w_m, th_a, w_a, i_a, u, t_f, ref, wref = rng.normal(size=9) * [30, 300, 1, 10, 0.1, 2, 3, 1, 5]
        d = _derivatives(th_m, w_m, th_a, w_a, i_a, u, ref, wref, t_f, 0.0, p, 0)
        torque = P.K_s * (th_m / P.N - th_a)
        d_torque = P.K_s * (w_m / P.N - w_a)
        dd_torque = P.K_s * (d[1] / P.N - d[3])
        model = K1 * u - K2 * d_torque - K3 * torque - K4 * d[3] - K5 * w_a - K6 * t_f
        assert dd_torque == pytest.approx(model, rel=1e-9, abs=1e-6)


@pytest.mark.parametrize("v", [-1e4, -3.0, -2e-3, 5e-4, 0.1, 50.0, 1.2e4])
def test_lugre_reaches_stribeck_steady_state(v):
    p = P.vector()
    z = 0.0
    for _ in range(20000):                   # the exact update allows long steps: 2000 s
        z, t_f = lugre_update(z, v, 0.1, p)
    expected = np.sign(v) * (P.F_c + (P.F_s - P.F_c) * np.exp(-(v / P.V_s) ** 2)) + P.sigma2 * v
    assert t_f == pytest.approx(expected, rel=1e-9)


def test_lugre_stuck_bristle_is_a_spring_damper():
    p = P.vector()
    v, h = 1e-7, 1e-4
    z, t_f = lugre_update(0.0, v, h, p)
    assert z == pytest.approx(v * h, rel=1e-6)
    assert t_f == pytest.approx(P.sigma0 * v * h + (P.sigma1 + P.sigma2) * v, rel=1e-6)


@settings(max_examples=300, deadline=None)
@given(v=st.floats(-2e4, 2e4, allow_nan=False), h=st.floats(1e-7, 1e-2),
       z0=st.floats(-P.F_s / P.sigma0, P.F_s / P.sigma0))
def test_lugre_bristle_state_stays_bounded(v, h, z0):
    z, _ = lugre_update(z0, v, h, P.vector())
    assert abs(z) <= P.F_s / P.sigma0 * (1 + 1e-12)


def test_bristle_state_bounded_at_thesis_10hz_speeds():
    plant = Plant(P, flags=FRICTION)
    t = np.arange(0, 1.0, 1e-3)
    z_max = speed_max = 0.0
    for tk in t:
        w = 2 * np.pi * 10
        plant.advance(0.0, 50 * np.sin(w * tk), 50 * w * np.cos(w * tk), 0.0, 1e-3)
        z_max = max(z_max, abs(plant.x[X_Z]))
        speed_max = max(speed_max, abs(plant.x[X_OMEGA_M]))
    assert speed_max > 5 * P.speed_max        # the motor really is driven far beyond its rating
    assert z_max <= P.F_s / P.sigma0


def test_input_limits_clip_drive_voltage_at_the_motors_peak_torque():
    # the DBC drive's current limit: |K_d U_d| <= T_m_max, 17.5 V of the 150 V supply
    assert P.command_limit() == P.T_m_max / P.K_d < P.U_d_max
    limited = Plant(P, flags=LIMITS)
    free = Plant(P, flags=0)
    limited.advance(1e4, 0.0, 0.0, 0.0, 1e-3)
    free.advance(1e4, 0.0, 0.0, 0.0, 1e-3)
    clipped = Plant(P, flags=0)
    clipped.advance(P.T_m_max / P.K_d, 0.0, 0.0, 0.0, 1e-3)
    assert limited.torque == pytest.approx(clipped.torque, rel=1e-12)
    assert limited.motor_torque == pytest.approx(P.T_m_max, rel=1e-12)
    assert free.torque > 10 * limited.torque


def test_the_voltage_limit_holds_where_it_is_below_the_current_limit():
    # a motor whose peak torque needs more than the supply: U_d_max is the limit
    strong = dataclasses.replace(P, T_m_max=10.0 * P.K_d * P.U_d_max)
    assert strong.command_limit() == P.U_d_max
    limited = Plant(strong, flags=LIMITS)
    limited.advance(1e4, 0.0, 0.0, 0.0, 1e-3)
    assert limited.motor_torque == pytest.approx(P.K_d * P.U_d_max, rel=1e-12)


def test_actuator_follows_a_slow_position_command_against_the_unpowered_motor():
    # U_d = 0: the actuator drags the reflected motor inertia J_d N^2 = 4.3 kg.m^2, so its
    # position loop is slow (about 2 Hz, docs/model.md); at 0.1 Hz it tracks closely.
    # (Friction off: reflected through the reducer, N F_c = 95 N.m of Coulomb friction makes
    # the actuator stick-slip at this speed.)
    plant = Plant(P, flags=0)
    w = 2 * np.pi * 0.1
    err = []
    for k in range(20000):
        tk = k * 1e-3
        plant.advance(0.0, 0.5 * np.sin(w * tk), 0.5 * w * np.cos(w * tk), 0.0, 1e-3)
        if tk > 10.0:
            err.append(abs(plant.x[X_THETA_A] - 0.5 * np.sin(w * (tk + 1e-3))))
    assert max(err) < 0.05 * 0.5


def test_stribeck_function_bounds():
    p = P.vector()
    for v in (0.0, 1e-4, 1e-3, 1.0, 1e3):
        g = lugre_stribeck(v, p) * P.sigma0
        assert P.F_c <= g <= P.F_s

"""The ratings envelope (issue 19, item 1; docs/model.md section 6): the rated sines' actuator
amplitude at each frequency keeps the loading motor's speed, RMS and peak torque and the
actuator's voltage within their ratings with ENVELOPE_HEADROOM; each constraint binds where it
should, the model's motor torque is the offline engine's, and the shipped GWO files stay inside
the continuous and the peak rating on every closed-loop rated scenario."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from elsd.experiments import configured
from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import (
    ENVELOPE_CONSTRAINTS, ENVELOPE_HEADROOM, RATED_AMPLITUDE_RAD, RATED_C, SCENARIOS, SHIPPED_RATINGS,
    EnvelopeChirp, Ratings, binding_constraint, envelope_amplitude, envelope_limits, full_amplitude_limit_hz,
    get_scenario, rated_sine, sine_motor_torque, speed_limited_amplitude,
)
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import load_params

P = load_params()
H = ENVELOPE_HEADROOM
GWO = ("stsmc_gwo", "pid_gwo")


def test_the_shipped_ratings_are_the_parameter_files():
    assert SHIPPED_RATINGS == Ratings.of(P)
    assert envelope_amplitude(P, 10.0) == envelope_amplitude(SHIPPED_RATINGS, 10.0)
    assert H == 0.9


def test_the_closed_form_rms_and_peak_are_the_models_in_the_time_domain():
    # T_m = J_d w_m' + (B_d + sigma2) w_m + F_c sgn(w_m) + C theta / N, w_m = N (1 + C/K_s) theta'
    for f, a in ((3.0, 0.5), (10.0, 0.2), (25.0, 0.03)):
        w, k = 2 * math.pi * f, 1 + RATED_C / P.K_s
        t = np.arange(200_000) / 200_000 / f          # one period, finely
        theta, dtheta, ddtheta = a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t)
        wm = P.N * k * dtheta
        tm = P.J_d * P.N * k * ddtheta + (P.B_d + P.sigma2) * wm + P.F_c * np.sign(wm) + RATED_C * theta / P.N
        rms, peak = sine_motor_torque(P, f, a)
        assert rms == pytest.approx(np.sqrt(np.mean(tm ** 2)), rel=1e-4)
        assert np.max(np.abs(tm)) <= peak <= np.max(np.abs(tm)) + P.F_s


def test_each_limit_holds_its_rating_with_the_headroom_at_equality():
    f = 10.0
    lim = envelope_limits(P, f)
    assert list(lim) == list(ENVELOPE_CONSTRAINTS) and lim["cap"] == RATED_AMPLITUDE_RAD
    w, k = 2 * math.pi * f, 1 + RATED_C / P.K_s
    assert P.N * lim["speed"] * w * k == pytest.approx(H * P.speed_max)
    assert lim["speed"] == pytest.approx(H * speed_limited_amplitude(P, f))
    assert sine_motor_torque(P, f, lim["rms_torque"])[0] == pytest.approx(H * P.T_m_nominal)
    assert sine_motor_torque(P, f, lim["peak_torque"])[1] == pytest.approx(H * min(P.T_m_max, P.K_d * P.U_d_max))
    # the actuator's drive: K_a U_a = J_a theta'' + B_a theta' - C theta
    a = lim["voltage"]
    assert a * math.hypot(P.J_a * w * w + RATED_C, P.B_a * w) / P.K_a == pytest.approx(H * P.U_a_max)
    # vectorised: the same numbers per frequency
    many = envelope_limits(P, np.array([5.0, f]))
    assert all(many[key][1] == pytest.approx(lim[key], rel=1e-12) for key in lim)


def test_on_the_shipped_plant_the_cap_binds_then_the_rms_torque():
    # measured: the full 0.5 rad up to 6.62 Hz, where the RMS motor torque reaches 0.9 x 100 N.m
    assert full_amplitude_limit_hz(P) == pytest.approx(6.6238, abs=1e-4)
    assert [binding_constraint(P, f) for f in (0.5, 1, 5, 6.6)] == ["cap"] * 4
    assert [binding_constraint(P, f) for f in (6.7, 7, 10, 15, 20, 30, 50)] == ["rms_torque"] * 7
    assert envelope_amplitude(P, 10.0) == pytest.approx(0.21896, rel=1e-4)
    # the old rule (0.9 x the speed limit) let 0.5 rad run at 10 Hz: 205 N.m RMS, twice the rating
    assert sine_motor_torque(P, 10.0, 0.5)[0] == pytest.approx(205.07, rel=1e-4)
    # docs/model.md section 6's table (python -m pytest -q -s tests/unit/test_envelope.py -k shipped_plant)
    for f in (1, 5, 7, 10, 12, 15, 20, 25):
        lim, a = envelope_limits(P, f), envelope_amplitude(P, f)
        rms, peak = sine_motor_torque(P, f, a)
        print(f"\n| {f} | " + " | ".join(f"{lim[k]:.4g}" for k in lim)
              + f" | **{a:.4g}** | {binding_constraint(P, f)} | {rms:.1f} / {peak:.1f} |", end="")


@pytest.mark.parametrize("changes,f_hz,expected", [
    # the motor torque unbounded: the speed binds above 0.9 x 11.37 Hz
    ({"T_m_nominal": 1e4, "T_m_max": 1e4}, 12.0, "speed"),
    # a peak below sqrt(2) x the continuous rating: the peak binds first
    ({"T_m_max": 110.0}, 10.0, "peak_torque"),
    # the DBC drive's voltage limit is the peak when K_d U_d_max is below T_m_max
    ({"U_d_max": 5.0}, 10.0, "peak_torque"),
    # a weak actuator drive: its voltage binds
    ({"U_a_max": 5.0}, 5.0, "voltage"),
])
def test_each_constraint_binds_where_its_rating_is_the_tightest(changes, f_hz, expected):
    q = replace(P, **changes)
    assert binding_constraint(q, f_hz) == expected
    assert envelope_amplitude(q, f_hz) == envelope_limits(q, f_hz)[expected] < RATED_AMPLITUDE_RAD
    if "U_d_max" in changes:
        assert envelope_limits(q, f_hz)["peak_torque"] == pytest.approx(
            (H * q.K_d * q.U_d_max - q.F_s) / (sine_motor_torque(q, f_hz, 1.0)[1] - q.F_s))


def test_the_rated_scenarios_run_at_the_envelope():
    for f in (1, 5, 10):
        a = envelope_amplitude(SHIPPED_RATINGS, f)
        assert SCENARIOS[f"rated-sine-{f}hz"].actuator.amplitude == a
        assert SCENARIOS[f"rated-extra-{f}hz"].actuator == SCENARIOS[f"rated-sine-{f}hz"].actuator
        assert f"{a:.4g} sin" in SCENARIOS[f"rated-sine-{f}hz"].description
    assert [SCENARIOS[f"rated-sine-{f}hz"].actuator.amplitude for f in (1, 5)] == [0.5, 0.5]
    assert SCENARIOS["rated-sine-10hz"].actuator.amplitude == pytest.approx(0.219, abs=5e-4)
    assert rated_sine(10.0, None, 2.0).actuator.amplitude == envelope_amplitude(SHIPPED_RATINGS, 10.0)
    # the closed extra-torque run (T_ref = 0: C = 0) asks less of the motor than the loaded sine
    for f in (5, 10, 20):
        assert envelope_amplitude(P, f, 0.0) >= envelope_amplitude(P, f)


def test_the_chirps_amplitude_follows_the_envelope_at_its_instantaneous_frequency():
    chirp = get_scenario("rated-chirp").actuator
    assert isinstance(chirp, EnvelopeChirp) and (chirp.f0_hz, chirp.f1_hz, chirp.duration_s) == (0.5, 10.0, 10.0)
    f = np.linspace(0.5, 10.0, 400)
    a = chirp.amplitude(f)[0]
    env = np.array([envelope_amplitude(SHIPPED_RATINGS, x) for x in f])
    # a smooth minimum: never above the envelope, within 2^(1/16) of it where the cap meets the RMS limit
    assert np.all(a <= env * (1 + 1e-12)) and np.all(a >= env / 2 ** (1 / 16))
    assert a[0] == pytest.approx(0.5, rel=1e-7) and a[-1] == pytest.approx(env[-1], rel=1e-6)
    # the speed and acceleration are the angle's (central differences at 0.1 ms): no jump where the
    # binding constraint changes; the acceleration jumps only where the sweep ends (f' to 0, as
    # elsd.reference.Chirp's: A (2 pi f') |cos| + 2 A' f' w |cos|, below 2 rad/s^2 here)
    t = np.arange(0.0, 12.0, 1e-4)
    theta, omega, alpha = chirp.sample(t)
    assert np.max(np.abs(np.gradient(theta, 1e-4) - omega)[1:-1]) < 1e-3 * np.max(np.abs(omega))
    inside = np.abs(t - 10.0) > 1.5e-4
    inside[[0, -1]] = False
    assert np.max(np.abs(np.gradient(omega, 1e-4) - alpha)[inside]) < 1e-3 * np.max(np.abs(alpha))
    assert np.max(np.abs(theta[t > 10.5])) == pytest.approx(env[-1], rel=1e-3)      # f1 held after the sweep


def _motor_torque(name: str, scenario, plant=P):
    gf = load_gain_file(default_gain_path(name))
    run = simulate_fast(*configured(SimSetup(scenario, P, 1e-3).on(plant), (gf.controller, gf.gains, gf.options)))
    assert not run.tripped, (name, scenario.name, run.trip_name)
    return plant.K_d * run.command


@pytest.mark.parametrize("name", GWO)
@pytest.mark.parametrize("f_hz", [5.0, 7.0, 10.0, 15.0])
def test_the_models_motor_torque_is_the_engines(name, f_hz):
    # the engine's motor torque K_d U_d over the steady part (after 2 s) against the model's at the
    # envelope's amplitude; measured (stsmc_gwo / pid_gwo): RMS 54.1 / 53.6 N.m against 51.4 at 5 Hz
    # (0.5 rad), 92.3 / 92.4, 92.3 / 94.8, 93.4 / 90.0 against 90.0 at 7, 10, 15 Hz: the tracking
    # loop's own excess, 0-5 %, inside the 10 % headroom; peaks 95.0 / 92.4 against 74.8 at 5 Hz,
    # 149.3 / 148.2, 141.2 / 146.1, 139.6 / 133.0 against 129.6-130.0: the loop's 3-20 N.m
    a = envelope_amplitude(P, f_hz)
    tm = _motor_torque(name, rated_sine(f_hz, a, 6.0))[2000:]
    rms, peak = sine_motor_torque(P, f_hz, a)
    print(f"\n{name} {f_hz:g} Hz {a:.4g} rad: engine RMS / peak {np.sqrt(np.mean(tm ** 2)):.1f} / "
          f"{np.max(np.abs(tm)):.1f} N.m, model {rms:.1f} / {peak:.1f}", end="")
    assert rms <= np.sqrt(np.mean(tm ** 2)) < 1.06 * rms
    assert np.sqrt(np.mean(tm ** 2)) < 0.96 * P.T_m_nominal
    assert peak < np.max(np.abs(tm)) < peak + 25.0


def _sliding_rms(x: np.ndarray, n: int) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(x * x)])
    return np.sqrt((c[n:] - c[:-n]) / n)


@pytest.mark.parametrize("name", GWO)
def test_the_shipped_gwo_files_stay_inside_the_continuous_and_peak_ratings_on_every_rated_scenario(name):
    # the I2t monitor is a first-order lag of T_m^2 (its time constant seconds or more): a 1 s
    # mean square within the rating keeps it there; the peak within the envelope's H x T_m_max.
    # Measured worst 1 s RMS / whole-run peak [N.m], stsmc_gwo and pid_gwo: rated-sine-10hz
    # 92.3 / 152.8 and 94.8 / 146.1, rated-chirp 93.1 / 154.1 and 93.9 / 148.5, rated-sine-5hz
    # 54.2 / 95.1 and 53.6 / 92.8, dwell-rated 93.5 / 152.9 and 94.8 / 148.5; the largest peaks are
    # the first samples of rated-random (143.8, 187.1) and rated-step (93.8, 152.9), outside the sine
    # envelope
    worst = {}
    for scenario in SCENARIOS.values():
        if "rated" not in scenario.tags or not scenario.loading_enabled:
            continue
        tm = _motor_torque(name, scenario)
        worst[scenario.name] = (float(np.max(_sliding_rms(tm, 1000))), float(np.max(np.abs(tm))))
    print("\n" + "\n".join(f"{name} {k}: worst 1 s RMS {r:.1f} N.m, peak {pk:.1f} N.m" for k, (r, pk) in worst.items()))
    assert {"rated-sine-10hz", "rated-chirp", "rated-random", "rated-step", "dwell-rated"} <= set(worst)
    assert all(rms < 0.97 * P.T_m_nominal and peak < H * P.T_m_max for rms, peak in worst.values()), worst


@pytest.mark.parametrize("name", GWO)
def test_a_corner_plant_draws_what_the_model_of_that_plant_says(name):
    # the amplitude is the nominal plant's envelope; on J_d x 1.3 the inertia term is 30 % larger, and
    # on K_d x 0.7 the command asks 1/0.7 of the torque: the model of the corner plant (sine_motor_torque
    # with its J_d, or over 0.7) is the engine's again, 0-8 % under it. Measured (printed): RMS of
    # K_d,nominal U_d at 10 Hz, 0.219 rad, stsmc_gwo / pid_gwo: J_d x1.3 118.8 / 122.1 N.m (model
    # 116.8), K_d x0.7 131.6 / 137.9 N.m (model 128.6): past the continuous rating
    from elsd.sim.corners import corners
    cs = corners(P)
    a = envelope_amplitude(P, 10.0)
    for corner, model in (("J_d x1.3", sine_motor_torque(cs["J_d x1.3"], 10.0, a)[0]),
                          ("K_d x0.7", sine_motor_torque(P, 10.0, a)[0] / 0.7)):
        tm = _motor_torque(name, rated_sine(10.0, a, 6.0), plant=cs[corner]) * P.K_d / cs[corner].K_d
        rms = float(np.sqrt(np.mean(tm[2000:] ** 2)))
        print(f"\n{name} {corner} 10 Hz: engine RMS {rms:.1f} N.m (of K_d,nominal U_d), model {model:.1f}", end="")
        assert model <= rms < 1.08 * model and rms > P.T_m_nominal


def test_a_rated_sine_on_another_bench_runs_at_that_benchs_envelope():
    from elsd.scenario import envelope_amplitude, get_scenario, on_bench
    from elsd.sim.corners import corners

    p = load_params()
    cs = corners(p)
    sc = get_scenario("rated-sine-10hz")
    for name in ("K_d x0.7", "J_d x1.3", "K_d x1.3"):
        a = on_bench(sc, cs[name], p).actuator.amplitude
        assert a == pytest.approx(envelope_amplitude(cs[name], 10.0), rel=1e-9)
    assert on_bench(sc, cs["K_d x0.7"], p).actuator.amplitude < 0.75 * sc.actuator.amplitude
    assert on_bench(sc, cs["K_s x1.3"], p).actuator.amplitude != sc.actuator.amplitude   # K_s is in the model too
    assert on_bench(sc, p, p) is sc                                   # the nominal bench: unchanged
    assert on_bench(get_scenario("rated-sine-1hz"), cs["K_d x0.7"], p).actuator.amplitude == 0.5   # the cap binds
    for name in ("thesis-sine-10hz", "rated-step", "rated-random", "rated-chirp"):
        sc = get_scenario(name)
        assert on_bench(sc, cs["K_d x0.7"], p) is sc                   # not a rated sine: as it is

"""The Kalman filter on the torque sensor (elsd/control/kalman.py, docs/model.md section 21):
its gain, its estimates, the svf default unchanged, the gain-file fields, the engines agreeing."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

from elsd.control import (
    C_FILTER, C_KAL, FILTERS, KIND_PID, KIND_STSMC, N_KALMAN_COEF, S_KAL, S_V2, ControlOptions, Controller, KalmanNoise,
    actuator_model,
)
from elsd.control.kalman import kalman_coefficients, kalman_matrices, kalman_model, kalman_reset, kalman_update
from elsd.control.differentiator import svf_coefficients, svf_reset, svf_update
from elsd.control.pid import pid_step
from elsd.control.stsmc import stsmc_step
from elsd.daemon.reload import prepare
from elsd.gains import (
    KALMAN_GAIN_FILES, KALMAN_SENSORS, default_gain_path, kalman_gain_path, load_gain_file, write_gain_file,
)
from elsd.scenario import get_scenario
from elsd.schema import ConfigError
from elsd.sim.engine import SimSetup, simulate_fast, simulate_reference
from plant_emulator.params import load_params
from tests.support.issue11_gains import ISSUE_11_PID, ISSUE_11_STSMC

P = load_params()
MODEL = P.loading_model()
DT = 1e-3


def setup_u_max() -> float:
    return SimSetup(get_scenario("rated-sine-1hz"), P).u_max


NOISE = KalmanNoise()
SHIPPED_KALMAN = [(name, sensor) for name in KALMAN_GAIN_FILES for sensor in KALMAN_SENSORS]
# The shipped files' filters (docs/model.md section 21 says how each was chosen): the default
# files for the emulator's sensor, the x4 files for 4x its noise (0.04 N*m rms, same step).
SHIPPED_NOISE = {
    ("stsmc_gwo", "default"): KalmanNoise(rate_noise=1.5e3),
    ("pid_gwo", "default"): KalmanNoise(rate_noise=2.5e3),
    ("stsmc_gwo", "x4"): KalmanNoise(0.04, 0.0153, 1.5e8, 3.5e3),
    ("pid_gwo", "x4"): KalmanNoise(0.04, 0.0153, 1e6, 2.5e3),
}


def test_the_steady_state_gain_is_the_limit_of_the_riccati_recursion():
    """Independent of scipy's DARE: iterate the covariance recursion from P = I to convergence."""
    for noise in (NOISE, KalmanNoise(0.04, 0.0153, 1e6, 0.0), KalmanNoise(0.0, 0.0153, 1e8, 2.5e3)):
        phi, _, q, r = kalman_model(MODEL, DT, noise)
        c = np.array([[1.0, 0.0, 0.0, 0.0]])
        p = np.eye(4)
        for _ in range(200000):
            s = (c @ p @ c.T)[0, 0] + r
            k = p @ c.T / s
            p_next = phi @ (p - k @ c @ p) @ phi.T + q
            if np.allclose(p_next, p, rtol=1e-13, atol=0.0):
                break
            p = p_next
        m_iter = (p @ c.T / ((c @ p @ c.T)[0, 0] + r)).ravel()
        _, _, m, p_are = kalman_matrices(MODEL, DT, noise)
        assert np.allclose(m, m_iter, rtol=1e-6, atol=0.0), (m, m_iter)
        assert np.allclose(p_are, p, rtol=1e-6, atol=0.0)


def test_the_process_noise_matrix_is_van_loans_integral():
    """Q_d against the integral of e^(A s) B_w q B_w' e^(A' s) by the trapezoid rule."""
    from scipy.linalg import expm
    K1, K2, K3 = MODEL[:3]
    a = np.zeros((4, 4))
    a[0, 1], a[1, 0], a[1, 1], a[1, 2], a[2, 3] = 1.0, -K3, -K2, 1.0, 1.0
    qc = np.diag([0.0, NOISE.rate_noise ** 2, 0.0, NOISE.process_noise ** 2])
    s = np.linspace(0.0, DT, 2001)
    f = np.array([expm(a * x) @ qc @ expm(a.T * x) for x in s])
    integral = np.trapezoid(f, s, axis=0)
    _, _, q, r = kalman_model(MODEL, DT, NOISE)
    assert np.allclose(q, integral, rtol=1e-5, atol=1e-12 * np.abs(integral).max())
    assert r == pytest.approx(0.01 ** 2 + 0.0153 ** 2 / 12)


def _loading_plant(T, dT, v, d, substeps=20):
    """One period of T'' = K1 v - K2 T' - K3 T + d with v, d held (RK4)."""
    K1, K2, K3 = MODEL[:3]
    h = DT / substeps

    def f(x):
        return np.array([x[1], K1 * v - K2 * x[1] - K3 * x[0] + d])
    x = np.array([T, dT])
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("f_hz", [1.0, 10.0])
def test_the_filter_estimates_torque_rate_and_disturbance_of_a_noisy_sine(f_hz):
    """The loading model driven to a 50 N*m sine (the command known, applied one period late as
    in the loop), a ramping disturbance, the sensor's noise 0.04 N*m and step 0.0153: after 0.5 s
    the torque within less than the sensor's error, the rate without the SVF's lag, the
disturbance unbiased."""
    coef = kalman_coefficients(MODEL, DT, KalmanNoise(0.04, 0.0153, 1e8, 1.5e3))
    K1, K2, K3 = MODEL[:3]
    rng = np.random.default_rng(3)
    w = 2 * math.pi * f_hz
    state = np.zeros(4)
    x = np.zeros(2)
    in_flight = [0.0, 0.0]
    err_t, err_r, err_d, raw_r, svf_r = [], [], [], [], []
    svf_coef, svf_state = svf_coefficients(250.0, DT), np.zeros(3)
    y_prev = 0.0
    for k in range(1500):
        t = k * DT
        d = 2e4 + 4e4 * t                                # N*m/s^2, ramping
        y = np.rint((x[0] + rng.normal(0, 0.04)) / 0.0153) * 0.0153
        if k == 0:
            kalman_reset(state, 0, y)
            svf_reset(svf_state, 0, y)
        svf_rate = svf_update(svf_state, 0, svf_coef, 0, y)
        d_est = kalman_update(state, 0, coef, 0, y, in_flight[1])
        # the command that makes T follow 50 sin(w t), from the model (computed now, applied
        # over the next period but one, as the loop does)
        tk = t + 1.5 * DT
        u = (-50 * w * w * math.sin(w * tk) + K2 * 50 * w * math.cos(w * tk) + K3 * 50 * math.sin(w * tk) - d) / K1
        if k > 500:
            err_t.append(state[0] - x[0])
            err_r.append(state[1] - x[1])
            err_d.append(d_est - d)
            raw_r.append((y - y_prev) / DT - x[1])
            svf_r.append(svf_rate - x[1])
        y_prev = y
        x = _loading_plant(x[0], x[1], in_flight[0], d)
        in_flight = [u, in_flight[0]]
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))
    sensor = math.sqrt(0.04 ** 2 + 0.0153 ** 2 / 12)     # the raw sample's error, rms
    assert rms(err_t) < 0.9 * sensor, rms(err_t)
    # the rate: no lag, so at 10 Hz far better than the SVF's (its 2/w_f lag dominates: 180 N*m/s
    # rms), at 1 Hz noisier than the SVF's (21 N*m/s: the rate noise the K1 margin needs)
    assert rms(err_r) < 40.0 and rms(err_r) < 0.65 * rms(raw_r), (rms(err_r), rms(raw_r))
    if f_hz == 10.0:
        assert rms(err_r) < 0.25 * rms(svf_r), (rms(err_r), rms(svf_r))
    # d (4.2e4 .. 8e4 N*m/s^2 over the window) is followed without the lag a ramp would leave
    # in a random-walk model: no bias, its noise below a fifth of its size
    assert abs(np.mean(err_d)) < 1e3 and rms(err_d) < 1.5e4, (np.mean(err_d), rms(err_d))


@pytest.mark.parametrize("kind, name, gains", [(KIND_STSMC, "stsmc", {"q": 300.0, "Y1": 0.007, "Y2": 18.0}),
                                               (KIND_PID, "pid", {"Kp": 0.1, "Ki": 2.0, "Kd": 0.003})])
def test_the_svf_default_is_the_laws_command_bit_for_bit(kind, name, gains):
    """Filter svf (the default, and what a file without `filter` runs) gives the law on the raw
    torque and its SVF derivative, as before the filter existed, bit for bit; kalman differs."""
    assert ControlOptions().filter == "svf"
    plain = Controller(name, gains, MODEL, 150.0, DT)
    kalman = Controller(name, gains, MODEL, 150.0, DT, options=ControlOptions(filter="kalman"))
    law = stsmc_step if kind == KIND_STSMC else pid_step
    law_state = np.zeros(8)
    rng = np.random.default_rng(5)
    differs = 0
    for _ in range(500):
        torque, t_ref, dt_ref, ddt_ref = rng.normal(0, 50, 4)
        u = plain.step(torque, t_ref, dt_ref, ddt_ref)
        assert u == law(law_state, plain.coef, torque, t_ref, dt_ref, ddt_ref)
        differs += kalman.step(torque, t_ref, dt_ref, ddt_ref) != u
    assert differs > 400


def test_filter_none_takes_the_raw_torque_and_its_backward_difference():
    gains = {"Kp": 0.0, "Ki": 0.0, "Kd": 1.0}
    ctrl = Controller("pid", gains, MODEL, 1e9, DT, options=ControlOptions(filter="none"))
    ctrl.step(2.0, 0.0, 0.0, 0.0)
    assert ctrl.step(2.5, 0.0, 0.0, 0.0) == pytest.approx(-(2.5 - 2.0) / DT, rel=1e-12)


def test_a_reload_between_filters_is_bumpless_for_the_pid():
    gains = {"Kp": 0.1, "Ki": 2.0, "Kd": 0.003}
    ctrl = Controller("pid", gains, MODEL, 150.0, DT, options=ControlOptions(filter="kalman"))
    rng = np.random.default_rng(1)
    for k in range(300):
        torque = 20 * math.sin(0.01 * k) + rng.normal(0, 0.04)
        u = ctrl.step(torque, 20.0, 0.0, 0.0)
    new = Controller("pid", {"Kp": 0.2, "Ki": 2.0, "Kd": 0.006}, MODEL, 150.0, DT,
                     options=ControlOptions(filter="kalman"))
    ctrl.retune(new.coef, 20.0 - torque, 0.0)
    # the new law on the last sample's estimates gives the last command: undo the step's effect
    # by comparing the next command against the old controller continued
    old = Controller("pid", gains, MODEL, 150.0, DT, options=ControlOptions(filter="kalman"))
    rng = np.random.default_rng(1)
    for k in range(300):
        old.step(20 * math.sin(0.01 * k) + rng.normal(0, 0.04), 20.0, 0.0, 0.0)
    nxt = 20 * math.sin(3.0)
    assert abs(ctrl.step(nxt, 20.0, 0.0, 0.0) - old.step(nxt, 20.0, 0.0, 0.0)) < 0.05 * abs(u) + 1e-3


@pytest.mark.parametrize("name, gains, new_gains", [
    ("pid", {"Kp": 0.1, "Ki": 2.0, "Kd": 0.003}, {"Kp": 0.2, "Ki": 2.0, "Kd": 0.006}),
    ("stsmc", {"q": 300.0, "Y1": 0.007, "Y2": 18.0}, {"q": 200.0, "Y1": 0.01, "Y2": 18.0})])
def test_a_reload_from_svf_into_kalman_is_bumpless(name, gains, new_gains):
    """The Kalman filter runs only in a kalman controller: a reload into it seeds it with the
    estimates it replaces (the last torque, the SVF rate, the observer's d). The command after
    the reload is then the one it would be had the filter run all along (converged on the same
    samples), within 1 % (without the seed the filter starts at T = 0: a bump of the whole
    reference)."""
    rng = np.random.default_rng(3)
    samples = [20 + 10 * math.sin(0.01 * k) + rng.normal(0, 0.04) for k in range(301)]
    ctrl = Controller(name, gains, MODEL, 150.0, DT)
    new = Controller(name, new_gains, MODEL, 150.0, DT, options=ControlOptions(filter="kalman"))
    # the filter run all along in ctrl's loop: on its torque and the commands it applied
    kcoef = new.coef[C_KAL:C_KAL + N_KALMAN_COEF].copy()
    kstate = np.zeros(4)
    kalman_reset(kstate, 0, samples[0])
    for k, torque in enumerate(samples[:-1]):
        if k:
            kalman_update(kstate, 0, kcoef, 0, torque, ctrl.state[S_V2])
        ctrl.step(torque, 25.0, 0.0, 0.0)
    converged = copy.deepcopy(ctrl)
    converged.state[S_KAL:S_KAL + 4] = kstate
    converged.coef[C_FILTER] = FILTERS.index("kalman")       # so its retune keeps that state
    for c in (ctrl, converged):
        c.retune(new.coef.copy(), 25.0 - samples[-2], 0.0)
    u_seeded = ctrl.step(samples[-1], 25.0, 0.0, 0.0)
    u_converged = converged.step(samples[-1], 25.0, 0.0, 0.0)
    assert abs(u_seeded - u_converged) < 0.01 * abs(u_converged) + 1e-3


def test_the_options_repr_keeps_the_campaign_digest_of_a_file_without_the_filter():
    assert repr(ControlOptions("motion", "eso", 50.0)) == (
        "ControlOptions(compensation='motion', observer='eso', observer_bandwidth_hz=50.0)")
    assert "kalman" in repr(ControlOptions(filter="kalman"))


# --- the gain file ---------------------------------------------------------------------------

def _doc(**changes):
    # the shipped PID without its filter field (filter: none): a file that names none is svf's
    doc = yaml.safe_load(default_gain_path("pid_gwo").read_text())
    del doc["filter"]
    doc.update(changes)
    return doc


def _refusal(tmp_path, doc) -> str:
    path = tmp_path / "gains.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as info:
        load_gain_file(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


KALMAN = {"sensor_noise_nm": 0.01, "sensor_step_nm": 0.0153, "process_noise": 1e8, "rate_noise": 1.5e3}


@pytest.mark.parametrize("changes, words", [
    ({"filter": "lowpass"}, ["'filter'", "none, svf, kalman"]),
    ({"filter": True}, ["'filter'", "none, svf, kalman"]),
    ({"kalman": KALMAN}, ["'kalman'", "only with 'filter: kalman'", "'svf'"]),
    ({"filter": "svf", "kalman": KALMAN}, ["'kalman'", "only with 'filter: kalman'"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "q": 1.0}},
     ["'kalman.q'", "sensor_noise_nm, sensor_step_nm, process_noise, rate_noise"]),
    ({"filter": "kalman", "kalman": {"sensor_noise_nm": 0.01, "sensor_step_nm": 0.0153, "rate_noise": 0.0}},
     ["'kalman.process_noise'"]),
    ({"filter": "kalman", "kalman": 0.01}, ["'kalman'", "mapping"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "sensor_noise_nm": -0.01}}, ["'kalman.sensor_noise_nm'", "[0, 10] N*m"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "sensor_step_nm": 11.0}}, ["'kalman.sensor_step_nm'", "[0, 10] N*m"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "sensor_noise_nm": "0.01 N*m"}}, ["'kalman.sensor_noise_nm'", "number"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "sensor_noise_nm": 0.0, "sensor_step_nm": 0.0}},
     ["'kalman.sensor_noise_nm'", "'kalman.sensor_step_nm'", "both 0"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "process_noise": 0.0}}, ["'kalman.process_noise'", "[1, 1e+12]"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "process_noise": float("inf")}}, ["'kalman.process_noise'", "finite"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "process_noise": True}}, ["'kalman.process_noise'", "number"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "rate_noise": -1.0}}, ["'kalman.rate_noise'", "[0, 1e+09]"]),
    ({"filter": "kalman", "kalman": {**KALMAN, "rate_noise": None}}, ["'kalman.rate_noise'", "number"]),
], ids=["filter_other", "filter_bool", "kalman_without_filter", "kalman_with_svf", "kalman_unknown_key",
        "kalman_missing_key", "kalman_not_mapping", "noise_negative", "step_above", "noise_string",
        "no_measurement_noise", "process_zero", "process_inf", "process_bool", "rate_negative", "rate_null"])
def test_the_gain_file_refuses_a_wrong_filter_field_in_one_line(tmp_path, changes, words):
    message = _refusal(tmp_path, _doc(**copy.deepcopy(changes)))
    for word in words:
        assert word in message, message


def test_the_filter_fields_load_round_trip_and_default_to_svf(tmp_path):
    path = tmp_path / "k.yaml"
    path.write_text(yaml.safe_dump(_doc()))
    assert load_gain_file(path).options.filter == "svf"
    path.write_text(yaml.safe_dump(_doc(filter="kalman")))
    bare = load_gain_file(path)
    assert bare.options.filter == "kalman" and bare.options.kalman == KalmanNoise()
    path.write_text(yaml.safe_dump(_doc(filter="kalman", kalman={**KALMAN, "process_noise": 1e6})))
    gf = load_gain_file(path)
    assert gf.options.kalman == KalmanNoise(0.01, 0.0153, 1e6, 1.5e3)
    write_gain_file(tmp_path / "again.yaml", gf)
    assert load_gain_file(tmp_path / "again.yaml") == gf
    path.write_text(yaml.safe_dump(_doc(filter="none")))
    assert load_gain_file(path).options.filter == "none"
    assert set(FILTERS) == {"none", "svf", "kalman"}


@pytest.mark.parametrize("name,sensor", SHIPPED_KALMAN)
def test_the_shipped_kalman_files_state_their_own_cost_and_the_daemon_takes_them(name, sensor):
    from elsd.tune.tuner import gain_file_cost
    svf = load_gain_file(ISSUE_11_STSMC if name == "stsmc_gwo" else ISSUE_11_PID)
    kal = load_gain_file(kalman_gain_path(name, sensor=sensor))
    assert kal.plant_params_sha256 == svf.plant_params_sha256 == P.digest
    # against issue 11's robust files (the shipped ones before issue 19's margin tunes): stsmc
    # has their gains, not retuned; pid was retuned on the same set with the filter.
    # Either way the file's cost is its own: the set's worst IAE with its switches
    assert (kal.gains == svf.gains) == (name == "stsmc_gwo")
    assert kal.robust == svf.robust or (kal.robust.set, kal.robust.risk) == (svf.robust.set, svf.robust.risk)
    assert gain_file_cost(kal, P) == pytest.approx(kal.cost_value, rel=1e-9)
    assert kal.cost_value < svf.cost_value
    assert kal.options == ControlOptions("motion", "eso", 50.0, "kalman", SHIPPED_NOISE[(name, sensor)])
    prepared = prepare(kalman_gain_path(name, sensor=sensor), kal.controller, MODEL, setup_u_max(), DT,
                       actuator=actuator_model(P), plant_digest=P.digest)
    assert prepared.coef[np.flatnonzero(prepared.coef)].size > 0


@pytest.mark.parametrize("name", KALMAN_GAIN_FILES)
def test_the_x4_files_filter_is_designed_for_the_sensor_the_bench_runs_it_at(name):
    """The x4 comparison ran the default file, a filter designed for a quarter of the noise it
    met (r of 0.01 N*m against the sensor's 0.04); the x4 file's r is the x4 sensor's."""
    from tests.support.kalman import SENSORS
    sensors = {label: (noise, step) for label, noise, step in SENSORS}
    for sensor in KALMAN_SENSORS:
        kal = load_gain_file(kalman_gain_path(name, sensor=sensor)).kalman
        assert (kal.sensor_noise_nm, kal.sensor_step_nm) == sensors[sensor]
    assert kalman_gain_path(name, sensor="x4").name == f"{name}_kalman_x4.yaml"
    with pytest.raises(ValueError, match="sensor must be one of default, x4"):
        kalman_gain_path(name, sensor="x2")


def test_at_the_x4_sensor_the_x4_file_puts_less_in_the_command_above_50_hz():
    """What matching the filter's r buys (docs/results.md section 11): at 4x the sensor noise
    the STSMC's command carries less above 50 Hz with the x4 file than with the default one
    (the same law gains), and its tracking does not suffer for it."""
    from tests.support.kalman import high_band_rms
    scenario = get_scenario("rated-sine-5hz").with_(duration_s=3.0, torque_noise_nm=0.04,
                                                    torque_resolution_nm=0.0153)
    hf, cost = {}, {}
    for sensor in KALMAN_SENSORS:
        gf = load_gain_file(kalman_gain_path("stsmc_gwo", sensor=sensor))
        run = simulate_fast(SimSetup(scenario, P, options=gf.options), gf.controller, gf.gains)
        assert not run.tripped
        hf[sensor], cost[sensor] = high_band_rms(run.command[-2000:], DT), run.cost
    assert hf["x4"] < 0.95 * hf["default"], hf
    assert cost["x4"] < 1.2 * cost["default"], cost


@pytest.mark.parametrize("name,sensor", SHIPPED_KALMAN)
def test_the_daemons_controller_and_both_engines_give_the_same_command_with_filter_kalman(name, sensor):
    """The daemon's Controller (built from the file as the reload builds it) stepped on the
    batch engine's samples gives its commands bit for bit; the reference engine (a Python loop
    over Controller and Plant) holds the compiled one within 1e-9."""
    gf = load_gain_file(kalman_gain_path(name, sensor=sensor))
    scenario = get_scenario("rated-sine-5hz").with_(duration_s=0.6, torque_noise_nm=0.04,
                                                    torque_resolution_nm=0.0153)
    setup = SimSetup(scenario, P, options=gf.options)
    fast = simulate_fast(setup, gf.controller, gf.gains)
    ref = simulate_reference(setup, gf.controller, gf.gains)
    assert not fast.tripped
    assert np.allclose(ref.command, fast.command, rtol=1e-9, atol=1e-9)
    prepared = prepare(kalman_gain_path(name, sensor=sensor), gf.controller, MODEL, setup_u_max(), DT,
                       actuator=actuator_model(P), plant_digest=P.digest)
    assert np.array_equal(prepared.coef, setup.coefficients(gf.controller, gf.gains))
    # and the kernel state carries the filter's estimate (the Kalman filter ran)
    ctrl = Controller(gf.controller, gf.gains, MODEL, setup.u_max, DT, options=gf.options,
                      actuator=actuator_model(P))
    ctrl.step(10.0, 10.0, 0.0, 0.0)
    ctrl.step(10.5, 10.0, 0.0, 0.0)
    assert ctrl.state[S_KAL] != 0.0


def test_every_control_kernel_module_is_in_the_kernel_cache_key():
    """numba's cache is keyed on each function's own file: a module whose kernels the closed
    loop inlines must be in plant_emulator/_jit.py's list, or an edit of it leaves a stale
    compiled loop (kalman.py was not, and the engine ran the old filter after an edit)."""
    from pathlib import Path
    from plant_emulator import _jit
    root = Path(_jit.__file__).resolve().parent.parent
    for path in sorted((root / "elsd" / "control").glob("*.py")):
        if "@njit" in path.read_text():
            assert str(path.relative_to(root)) in _jit._KERNEL_SOURCES, path


def test_a_tune_with_the_filter_writes_a_file_that_runs_it(tmp_path):
    """The tuner's gain file names the filter and its noise it was tuned with (it dropped them,
    and the file ran svf)."""
    from elsd.tune.tuner import tune_gwo
    options = ControlOptions("motion", "eso", 50.0, "kalman", KalmanNoise(0.02, 0.0153, 1e6, 10.0))
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=0.05), P, options=options)
    result = tune_gwo(setup, "pid", agents=3, iterations=1, seed=1)
    assert result.gain_file.options == options
    write_gain_file(tmp_path / "tuned.yaml", result.gain_file)
    assert load_gain_file(tmp_path / "tuned.yaml").options == options
    plain = tune_gwo(replace_options(setup, ControlOptions("motion", "eso", 50.0)), "pid", agents=3,
                     iterations=1, seed=1)
    assert plain.gain_file.filter == "svf" and plain.gain_file.kalman is None


def replace_options(setup, options):
    from dataclasses import replace
    return replace(setup, options=options)


def test_the_daemon_runs_a_kalman_file_with_the_filter():
    from types import SimpleNamespace
    from elsd.daemon.config import control_options
    gf = load_gain_file(kalman_gain_path("stsmc_gwo"))
    config = SimpleNamespace(compensation=None, observer=None, observer_bandwidth_hz=None)
    assert control_options(config, gf) == gf.options


@pytest.mark.parametrize("name,sensor", SHIPPED_KALMAN)
def test_the_shipped_kalman_files_keep_the_robust_sets_gain_margin_on_k1(name, sensor):
    """The robust set asks the loop to stay stable with K1 x 2 (elsd/tune/robust.py). The filter
    trusts the model's K1: without its rate noise the margin fell to 1.4 (measured, docs/model.md
    section 21); the shipped noise parameters keep it."""
    from elsd.sim.margin import gain_margin
    from elsd.tune.robust import RobustCost
    gf = load_gain_file(kalman_gain_path(name, sensor=sensor))
    cost = RobustCost(P, gf.controller, "robust", options=gf.options, dt=gf.period_s)
    assert gain_margin(cost.margin_setup, gf.controller, gf.gains) >= cost.set.k1_margin
    from dataclasses import replace
    trusting = replace(gf.options, kalman=replace(gf.kalman, rate_noise=0.0))
    cost0 = RobustCost(P, gf.controller, "robust", options=trusting, dt=gf.period_s)
    assert gain_margin(cost0.margin_setup, gf.controller, gf.gains) < cost.set.k1_margin

"""Candidate estimators of dT/dt for the loading-torque controllers, the torque signals and sensor
models they are judged on, and the metrics: what tests/bench/bench_differentiator.py prints as a
table and tests/unit/test_differentiator_choice.py asserts the choice on.

Estimators, each a numba scalar update `update(state, i, coef, j, value) -> dT/dt` like
`svf_update`, run on torque-sensor signals sampled at 1 kHz:
- the state-variable filter of elsd.control.differentiator at several bandwidths;
- Levant's first-order robust exact differentiator (Levant 1998, 2003),
      z0' = -lambda1 L^(1/2) |z0 - f|^(1/2) sgn(z0 - f) + z1,   z1' = -lambda0 L sgn(z0 - f),
  lambda1 = 1.5, lambda0 = 1.1, L = the signal's bound on |T''| (and x3, x0.3), and, as a
  deployed differentiator must, one L for every signal: the envelope of rated torque at 10 Hz
  (`L env`). Three discretizations:
    euler    explicit Euler at the sample period. For a first-order differentiator this *is*
             Livne & Levant's homogeneous discrete differentiator (Automatica 2014): its Taylor
             terms z_{i+s} tau^s / s! start at s = 2 and so vanish for n = 1.
    sub20    explicit Euler on 20 substeps of 50 us, the input linearly interpolated between
             the previous and the current sample (the first-order hold the SVF also assumes).
    implicit implicit (backward) Euler with the set-valued sign, solved in closed form
             (Brogliato, Polyakov, Efimov, IEEE TAC 2020): no discretization chattering. While
             the sample-to-sample change of the slope stays within lambda0 L dt, the sign is
             interior and z1 is exactly the backward difference; beyond, z1 is rate-limited.
- a plain backward difference (T[k] - T[k-1]) / dt.

Signals: 100 N.m sines at 1, 5, 10 Hz and the band-limited random torque of scenario
rated-random (50 N.m rms, 0.1-3 Hz, seed 3), each clean, quantized to 0.001 and 0.01 N.m, and
with white noise of 0.01 and 0.05 N.m std. Metrics over t >= 0.5 s against the exact derivative:
RMS and max error, and the delay that minimizes the squared error between the estimate and the
delayed truth (integer-lag search, refined by a parabola through the three best lags); and the
tracking error an STSMC sliding ideally on the measured surface would keep, e' + q e = error.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from elsd.control.differentiator import svf_coefficients, svf_reset, svf_update
from elsd.reference import BandLimitedRandom, Sine

DT = 1e-3
DURATION_S = 5.5
TRANSIENT_S = 0.5
LAMBDA0, LAMBDA1 = 1.1, 1.5           # Levant 2003, first order
SUBSTEPS = 20
SVF_BANDWIDTHS_HZ = (50.0, 100.0, 150.0, 250.0, 400.0)
L_FACTORS = (1.0, 3.0, 0.3)
LAGS = np.arange(-10, 41)              # delay search range [samples]
NOISE_SEED = 7
# A deployed differentiator cannot take L from the signal: the envelope is the rated 100 N.m
# at the top test frequency, 10 Hz (where scenario rated-chirp ends), 100 (2 pi 10)^2.
L_ENVELOPE = 100.0 * (2.0 * math.pi * 10.0) ** 2
Q_STSMC = 5.0                          # sliding-surface slope for the implied tracking error


# --- estimators: state[i:i+3] = z0, z1, previous input; coef[j:j+4] = a, b, dt, substeps --------

def levant_coefficients(lipschitz: float, dt: float, substeps: int = 1) -> np.ndarray:
    """a = lambda1 L^(1/2), b = lambda0 L; L bounds |T''| [N.m/s^2]."""
    return np.array([LAMBDA1 * math.sqrt(lipschitz), LAMBDA0 * lipschitz, dt, float(substeps)])


@njit(cache=True)
def levant_reset(state, i, value):
    state[i] = value
    state[i + 1] = 0.0
    state[i + 2] = value


@njit(cache=True)
def _levant_euler_step(state, i, a, b, h, f):
    sigma = state[i] - f
    sgn = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
    state[i] += h * (state[i + 1] - a * math.sqrt(abs(sigma)) * sgn)
    state[i + 1] -= h * b * sgn


@njit(cache=True)
def levant_euler_update(state, i, coef, j, value):
    _levant_euler_step(state, i, coef[j], coef[j + 1], coef[j + 2], value)
    state[i + 2] = value
    return state[i + 1]


@njit(cache=True)
def levant_substep_update(state, i, coef, j, value):
    n = int(coef[j + 3])
    h = coef[j + 2] / n
    prev = state[i + 2]
    for m in range(n):
        _levant_euler_step(state, i, coef[j], coef[j + 1], h, prev + (value - prev) * m / n)
    state[i + 2] = value
    return state[i + 1]


@njit(cache=True)
def levant_implicit_update(state, i, coef, j, value):
    # z0+ = z0 + h (z1+ - a |s|^(1/2) sgn s), z1+ = z1 - h b Sgn(s), s = z0+ - f. With
    # w = z0 + h z1 - f: s + h a |s|^(1/2) sgn s + h^2 b Sgn(s) = w, so s = 0 while
    # |w| <= h^2 b, else sgn s = sgn w and |s|^(1/2) is the positive root of r^2 + h a r - c.
    a, b, h = coef[j], coef[j + 1], coef[j + 2]
    w = state[i] + h * state[i + 1] - value
    c = abs(w) - h * h * b
    if c <= 0.0:
        state[i] = value
        state[i + 1] -= w / h
    else:
        sgn = 1.0 if w > 0.0 else -1.0
        r = 0.5 * (math.sqrt(h * h * a * a + 4.0 * c) - h * a)
        state[i] = value + sgn * r * r
        state[i + 1] -= h * b * sgn
    state[i + 2] = value
    return state[i + 1]


@njit(cache=True)
def backward_difference_update(state, i, coef, j, value):
    d = (value - state[i + 2]) / coef[j]
    state[i + 2] = value
    return d


def _runner(update, reset):
    @njit
    def run(coef, x, out):
        state = np.zeros(3)
        reset(state, 0, x[0])
        for k in range(x.size):
            out[k] = update(state, 0, coef, 0, x[k])
    return run


@dataclass(frozen=True)
class Estimator:
    name: str
    run: object
    coefficients: object              # signal's |T''| bound -> coefficient vector
    deployable: bool                  # parameters fixed in advance, not taken from the signal


def estimators() -> list[Estimator]:
    svf = _runner(svf_update, svf_reset)
    out = [Estimator(f"SVF {bw:.0f} Hz", svf, lambda _, bw=bw: svf_coefficients(bw, DT), True)
           for bw in SVF_BANDWIDTHS_HZ]
    for label, update, substeps in (("euler", levant_euler_update, 1),
                                    ("sub20", levant_substep_update, SUBSTEPS),
                                    ("implicit", levant_implicit_update, 1)):
        run = _runner(update, levant_reset)
        out += [Estimator(f"Levant {label} L x{g:g}", run,
                          lambda lip, g=g, s=substeps: levant_coefficients(g * lip, DT, s), False)
                for g in L_FACTORS]
        out.append(Estimator(f"Levant {label} L env", run,
                             lambda _, s=substeps: levant_coefficients(L_ENVELOPE, DT, s), True))
    out.append(Estimator("backward difference", _runner(backward_difference_update, levant_reset),
                         lambda _: np.array([DT]), True))
    return out


# --- signals and sensor effects ---------------------------------------------------------------

@dataclass(frozen=True)
class Signal:
    name: str
    torque: np.ndarray
    d_torque: np.ndarray
    dd_torque: np.ndarray

    @property
    def lipschitz(self) -> float:
        """Bound on |T''| that L is set from."""
        return float(np.max(np.abs(self.dd_torque)))


def signals() -> list[Signal]:
    t = np.arange(int(round(DURATION_S / DT))) * DT
    gens = [(f"sine {f} Hz", Sine(100.0, f)) for f in (1, 5, 10)]
    gens.append(("random 0.1-3 Hz", BandLimitedRandom(50.0, 0.1, 3.0, seed=3)))
    return [Signal(name, *gen.sample(t)) for name, gen in gens]


def _quantize(step):
    return lambda x, rng: np.round(x / step) * step


def _white(std):
    return lambda x, rng: x + rng.normal(0.0, std, x.size)


SENSORS = {
    "clean": lambda x, rng: x,
    "quantized 0.001 N.m": _quantize(0.001),
    "quantized 0.01 N.m": _quantize(0.01),
    "noise 0.01 N.m": _white(0.01),
    "noise 0.05 N.m": _white(0.05),
}


def measure(sensor: str, signal: Signal) -> np.ndarray:
    return SENSORS[sensor](signal.torque, np.random.default_rng(NOISE_SEED))


# --- metrics ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Metrics:
    rms: float
    max: float
    delay_ms: float                   # nan when the best lag is at the edge of LAGS
    tracking_rms: float               # STSMC tracking error the derivative error implies [N.m]


def delay_ms(estimate: np.ndarray, truth: np.ndarray, k0: int) -> float:
    n = truth.size + LAGS[0]
    sse = np.array([np.sum((estimate[k0:n] - truth[k0 - lag:n - lag]) ** 2) for lag in LAGS])
    m = int(np.argmin(sse))
    if m in (0, LAGS.size - 1):
        return math.nan
    curv = sse[m - 1] - 2.0 * sse[m] + sse[m + 1]
    return (LAGS[m] + 0.5 * (sse[m - 1] - sse[m + 1]) / curv) * DT * 1e3


def implied_tracking_error(err: np.ndarray, q: float) -> np.ndarray:
    """On the measured surface s = (T_ref' - T_est') + q e = 0 the true error obeys
    e' + q e = T_est' - T' = err: the derivative error low-passed at q (exact for err held)."""
    a = math.exp(-q * DT)
    e = np.zeros_like(err)
    for k in range(1, err.size):
        e[k] = a * e[k - 1] + (1.0 - a) / q * err[k - 1]
    return e


def metrics(estimate: np.ndarray, truth: np.ndarray) -> Metrics:
    k0 = int(round(TRANSIENT_S / DT))
    err = estimate[k0:] - truth[k0:]
    settle = int(round(5.0 / Q_STSMC / DT))        # the e filter's start-up, 5 time constants
    e = implied_tracking_error(err, Q_STSMC)[settle:]
    return Metrics(float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err))),
                   delay_ms(estimate, truth, k0), float(np.sqrt(np.mean(e ** 2))))


def evaluate(estimator: Estimator, signal: Signal, sensor: str) -> Metrics:
    measured = measure(sensor, signal)
    out = np.empty_like(measured)
    estimator.run(estimator.coefficients(signal.lipschitz), measured, out)
    return metrics(out, signal.d_torque)


def cost_us(estimator: Estimator, n: int = 200_000, repeats: int = 31) -> float:
    """Median time per sample of the update inside a compiled loop, as it runs in a kernel."""
    x = 100.0 * np.sin(2.0 * math.pi * 5.0 * DT * np.arange(n))
    out = np.empty_like(x)
    coef = estimator.coefficients(100.0 * (2.0 * math.pi * 5.0) ** 2)
    estimator.run(coef, x, out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        estimator.run(coef, x, out)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / n * 1e6


def measure_all(ests: list[Estimator], sigs: list[Signal]) -> dict:
    """results[sensor][signal name][estimator name] -> Metrics."""
    return {sensor: {s.name: {e.name: evaluate(e, s, sensor) for e in ests} for s in sigs}
            for sensor in SENSORS}


def worst_case(results: dict, sigs: list[Signal], names: list[str]) -> dict[str, float]:
    """Each estimator's highest relative_rms over the sensor conditions."""
    return {n: max(relative_rms(results[sensor], sigs, n) for sensor in SENSORS) for n in names}


def relative_rms(per_signal, sigs, name: str) -> float:
    """Mean over the signals of rms derivative error / rms(T'), so no signal dominates."""
    return float(np.mean([per_signal[s.name][name].rms / np.sqrt(np.mean(s.d_torque ** 2))
                          for s in sigs]))


def relative_tracking(per_signal, sigs, name: str) -> float:
    return float(np.mean([per_signal[s.name][name].tracking_rms / np.sqrt(np.mean(s.torque ** 2))
                          for s in sigs]))


def svf_noise(bandwidth_hz: float, std: float, n: int = 200_000) -> tuple[float, float]:
    """RMS of the SVF's derivative output for white sensor noise alone, and of the tracking
    error it implies."""
    x = np.random.default_rng(NOISE_SEED).normal(0.0, std, n)
    out = np.empty_like(x)
    _runner(svf_update, svf_reset)(svf_coefficients(bandwidth_hz, DT), x, out)
    e = implied_tracking_error(out, Q_STSMC)
    return float(np.sqrt(np.mean(out[1000:] ** 2))), float(np.sqrt(np.mean(e[2000:] ** 2)))

"""The linearised loop of issue 19's margin analysis (docs/measurements/issue19-margin.md).

L(z) = C(z) P(z): P the ZOH loading model K1 / (s^2 + K2 s + K3) with the one-period transport
delay, C the controller from the measured torque to the command: the law's linear part (PID;
the STSMC's U_equ, its sqrt and sgn replaced by a boundary layer's slopes, or dropped), the
torque-rate estimate (the SVF at 250 Hz or the backward difference of `filter: none`) and the
ESO's compensation -d_hat / K1 (the ESO fed the command of two periods ago, as the kernel does).
Prints each phase crossover above 20 Hz and its gain margin 1 / |L|.

    PYTHONPATH=. python docs/measurements/issue19-margin/linear_loop.py
"""
import math

import numpy as np
from scipy.signal import cont2discrete

from elsd.control.differentiator import svf_coefficients
from elsd.control.observer import eso_matrices
from plant_emulator.params import load_params

P = load_params(None)
K1, K2, K3 = P.loading_model("armature_voltage")[:3]
DT = 1e-3
PID = (0.06790391053407431, 0.0003218279638076857, 0.0016557731081439557)     # pid_gwo.yaml
STSMC = (144.98193340389983, 0.031866056426841184, 0.026422644920554746)       # stsmc_gwo.yaml


def plant(z):
    a, b = np.array([[0.0, 1.0], [-K3, -K2]]), np.array([[0.0], [K1]])
    ad, bd, cd, _, _ = cont2discrete((a, b, np.array([[1.0, 0.0]]), np.zeros((1, 1))), DT, method="zoh")
    return np.array([(cd @ np.linalg.solve(zz * np.eye(2) - ad, bd))[0, 0] / zz for zz in z])


def rate(z, estimator):
    if estimator == "none":
        return (1.0 - 1.0 / z) / DT
    c = svf_coefficients(250.0, DT)
    phi, g0, g1 = c[:4].reshape(2, 2), c[4:6], c[6:8]
    return np.array([np.linalg.solve(np.eye(2) - phi / zz, g0 / zz + g1 * (1.0 - 1.0 / zz))[1] for zz in z])


def eso(z, bandwidth_hz=50.0):
    """d_hat = Et T + Ev u."""
    phi, g, m = eso_matrices((K1, K2, K3), bandwidth_hz, DT)
    imc = np.eye(3) - np.outer(m, [1.0, 0.0, 0.0])
    a, gv = imc @ phi, imc @ g
    et, ev = [], []
    for zz in z:
        inv = np.linalg.inv(np.eye(3) - a / zz)
        et.append((inv @ m)[2])
        ev.append((inv @ gv)[2] / zz**2)
    return np.array(et), np.array(ev)


def controller(kind, gains, z, estimator="svf", phi=None, sqrt_dropped=True, observer=True):
    s_rate = rate(z, estimator)
    if kind == "pid":
        kp, ki, kd = gains
        law = -(kp + ki * DT / (z - 1.0) + kd * s_rate)
    else:
        q, y1, y2 = gains
        s = -s_rate - q                                   # s per unit of T (e = -T)
        law = (K2 * s_rate + K3 - q * s_rate) / K1
        if phi is not None:                               # the boundary layer's slopes
            law = law + y1 * s / math.sqrt(phi) + y2 * DT / (z - 1.0) * s / phi
    if not observer:
        return -law
    et, ev = eso(z)
    return -(law - et / K1) / (1.0 + ev / K1)


def crossovers(kind, gains, **kw):
    f = np.linspace(20.0, 499.0, 20000)
    z = np.exp(2j * np.pi * f * DT)
    loop = controller(kind, gains, z, **kw) * plant(z)
    out = []
    for i in range(1, f.size):
        if np.imag(loop[i - 1]) * np.imag(loop[i]) < 0.0 and np.real(loop[i]) < 0.0:
            out.append((round(float(f[i]), 1), round(float(1.0 / abs(loop[i])), 3)))
    return out


if __name__ == "__main__":
    f = 84.0
    z = np.exp(2j * np.pi * np.array([f]) * DT)
    w = 2.0 * np.pi * f
    print(f"at {f:g} Hz: the SVF's lag {math.degrees(math.pi / 2 - np.angle(rate(z, 'svf')[0])):.1f} deg, "
          f"the backward difference's {math.degrees(math.pi / 2 - np.angle(rate(z, 'none')[0])):.1f} deg, "
          f"the ZOH and the delay {math.degrees(np.angle(K1 / (-(w * w) + 1j * w * K2 + K3)) - np.angle(plant(z)[0])) % 360:.1f} deg")
    rows = [("PID, SVF", "pid", PID, {}), ("PID, filter none", "pid", PID, {"estimator": "none"}),
            ("PID, SVF, no ESO", "pid", PID, {"observer": False}),
            ("STSMC linear part (sqrt, sgn dropped), SVF", "stsmc", STSMC, {}),
            ("STSMC linear part, filter none", "stsmc", STSMC, {"estimator": "none"}),
            ("STSMC, boundary layer 1e4, SVF", "stsmc", STSMC, {"phi": 1e4}),
            ("STSMC, boundary layer 1e4, filter none", "stsmc", STSMC, {"phi": 1e4, "estimator": "none"}),
            ("STSMC, boundary layer 3e4, SVF", "stsmc", STSMC, {"phi": 3e4})]
    for label, kind, gains, kw in rows:
        print(f"{label}: phase crossovers (Hz, gain margin) {crossovers(kind, gains, **kw)}")

"""Gain reload (SIGHUP, `elsd ctl reload`): validate off the loop, swap bumplessly in it.

`prepare` runs in a non-real-time thread: it loads the gain file completely (load_gain_file
is strict) and builds the new coefficient vector, so the loop only copies numbers.
`swap` runs in the loop between two controller steps, in place, without allocating.

What bumpless means for each controller:
- PID, u = Kp e + I + Kd (T_ref' - T'_est): the integrator I is shifted by
  (Kp - Kp') e + (Kd - Kd') e' at the last sample, so the new law evaluated on the last sample
  gives the command the old one gave: u is continuous, and from there on it moves only with
  the error and the new Ki. With Ki' = 0 the shifted I stays as a constant offset.
- STSMC, u = U_equ(q) + Y1 |s|^(1/2) sgn(s) + integral(Y2 sgn(s)): the super-twisting
  integral and the differentiator state are kept as they are. The integral is the controller's
  estimate of the lumped disturbance; shifting it to hide a step would corrupt that estimate,
  and the switching term is discontinuous by design anyway. So u may step once by the change of
  U_equ (through q) and of Y1 |s|^(1/2) at the current s; no state is reset, nothing re-converges
  from zero.
- The switches (compensation, observer, its bandwidth), either law: the observer's estimate
  (T, T', d), its record of the commands applied and the actuator-integrator estimate run in
  every period whatever the switches say, so they are kept as they are and are valid under the
  new coefficients (a new bandwidth changes only the observer's gain). Turning the observer on
  adds its converged estimate -d/K1 at once, turning the motion compensation on adds U_Gamma at
  once: these terms are the new law, so u steps by them once; the PID integrator is not shifted
  to hide them (it would then cancel the compensation until Ki wound it back).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elsd.control import Controller, coefficients
from elsd.control import pid
from elsd.gains import GainFile, load_gain_file
from elsd.schema import ConfigError

# The differentiator holds (x1, x2 = dT/dt estimate, previous input) from S_DIFF on; x2 is the
# estimate the last step used.
_PID_SVF_RATE = pid.S_DIFF + 1


@dataclass(frozen=True)
class PreparedGains:
    path: Path
    gain_file: GainFile
    coef: np.ndarray


def prepare(path: Path, controller: str, loading_model, u_max: float, dt: float,
            options_for=None, actuator=None) -> PreparedGains:
    """Load and check a gain file for `controller`; ConfigError says why it cannot be used.

    options_for(gain_file) -> ControlOptions: the switches to run it with (default: the file's,
    the daemon's configuration may override them); actuator: `actuator_model(params)`."""
    gain_file = load_gain_file(path)
    if gain_file.controller != controller:
        raise ConfigError(f"{path}: field 'controller' is '{gain_file.controller}', but the daemon "
                          f"runs '{controller}'; a reload cannot change the controller type "
                          f"(restart the daemon with controller.type: {gain_file.controller})")
    options = gain_file.options if options_for is None else options_for(gain_file)
    try:
        coef = coefficients(controller, gain_file.gains, loading_model, u_max, dt,
                            options=options, actuator=actuator)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return PreparedGains(Path(path), gain_file, coef)


def swap(ctrl: Controller, new_coef: np.ndarray, error: float, dt_ref: float) -> None:
    """Replace ctrl's coefficients by new_coef, bumplessly (module docstring).

    error, dt_ref: e = T_ref - T and T_ref' of the last sample the controller stepped on."""
    if ctrl.name == "pid":
        error_rate = dt_ref - ctrl.state[_PID_SVF_RATE]
        old = ctrl.coef
        ctrl.state[pid.S_INT] += ((old[pid.C_KP] - new_coef[pid.C_KP]) * error
                                  + (old[pid.C_KD] - new_coef[pid.C_KD]) * error_rate)
    ctrl.coef[:] = new_coef

"""What a control law declares about itself, in one place: `ControllerSpec`.

Each law's module (elsd/control/pid.py, stsmc.py) defines its SPEC: its gains (name, SI unit,
bounds), how they pack into its numba kernel's coefficient block, and how a reload retunes it
bumplessly. Gain files (elsd/gains.py), the tuner (elsd/tune), the daemon's configuration and
its reload (elsd/daemon) read the spec through `elsd.control.CONTROLLERS`; none of them names a
law's gains or indexes its vectors. Adding a law is its module plus its registration in
elsd/control/__init__.py (the spec in CONTROLLERS, its kernel's branch in controller_step).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GainSpec:
    """One controller gain.

    tuning: (lower, upper) the optimizer searches by default, the project's box.
    thesis: (lower, upper) of thesis Table 4.4, searched with `elsd tune --bounds thesis`.
    admissible: (lower, upper) a gain file may hold whatever method produced it; contains both.
    """

    name: str
    unit: str
    tuning: tuple[float, float]
    thesis: tuple[float, float]
    admissible: tuple[float, float]


@dataclass(frozen=True)
class ControllerSpec:
    """One control law.

    name: its controller.type and gain-file `controller`.
    kind: the code controller_step dispatches on to `step`, its numba kernel
        step(state, coef, torque, t_ref, dt_ref, ddt_ref) -> U_d.
    n_coef, n_state: the sizes of its blocks at the start of the coefficient and state vectors.
    pack(values, loading_model, u_max, dt, diff_bandwidth_hz): its coefficient block from the
        gain values in `gains` order.
    retune(state, old_coef, new_coef, error, dt_ref): make the switch from old_coef to new_coef
        bumpless by adjusting `state` in place, without allocating (None: nothing to adjust);
        error, dt_ref: e and T_ref' of the last sample stepped on.
    default_gain_file: the shipped gain file (elsd/data/gains/) the daemon runs it with unless
        its configuration names another.
    """

    name: str
    kind: int
    gains: tuple[GainSpec, ...]
    n_coef: int
    n_state: int
    step: Callable
    pack: Callable[..., np.ndarray]
    default_gain_file: str
    retune: Callable[[np.ndarray, np.ndarray, np.ndarray, float, float], None] | None = None

    @property
    def gain_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gains)

    def gain_values(self, gains: Mapping[str, float] | Sequence[float]) -> list[float]:
        """The gains in `gains` order, from a mapping by name or a sequence already in order."""
        if isinstance(gains, Mapping):
            return [gains[n] for n in self.gain_names]
        values = list(gains)
        if len(values) != len(self.gains):
            raise ValueError(f"{self.name} takes {len(self.gains)} gains ({', '.join(self.gain_names)}), "
                             f"got {len(values)}")
        return values

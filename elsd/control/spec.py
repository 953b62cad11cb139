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
from dataclasses import dataclass, replace

import numpy as np

from plant_emulator.params import MOTOR_TORQUE, check_command

# A gain that multiplies into the command is declared in the voltage drive's units (the thesis'
# drive); for a torque drive it is K_d times as large (T_m = K_d U_d), so its bounds are the
# declared ones times the thesis' drive constant K_d = 20 N*m/V (Table 3.2): the same boxes hold
# the same loops on either drive (docs/model.md, "Torque input").
TORQUE_PER_VOLT = 20.0


@dataclass(frozen=True)
class GainSpec:
    """One controller gain.

    tuning: (lower, upper) the optimizer searches by default, the project's box.
    thesis: (lower, upper) of thesis Table 4.4, searched with `elsd tune --bounds thesis`.
    admissible: (lower, upper) a gain file may hold whatever method produced it; contains both.
    unit and the bounds are the armature-voltage drive's. torque_unit: the gain's unit for a
    motor-torque drive, whose bounds are these times TORQUE_PER_VOLT; None: the gain does not
    multiply into the command (its unit and bounds are the same for both drives).
    """

    name: str
    unit: str
    tuning: tuple[float, float]
    thesis: tuple[float, float]
    admissible: tuple[float, float]
    torque_unit: str | None = None

    def for_command(self, command: str) -> "GainSpec":
        """This gain for a drive taking `command` (plant_emulator.params.COMMAND_QUANTITIES)."""
        if check_command(command) != MOTOR_TORQUE or self.torque_unit is None:
            return self

        def scaled(bounds: tuple[float, float]) -> tuple[float, float]:
            return bounds[0] * TORQUE_PER_VOLT, bounds[1] * TORQUE_PER_VOLT
        return replace(self, unit=self.torque_unit, tuning=scaled(self.tuning), thesis=scaled(self.thesis),
                       admissible=scaled(self.admissible), torque_unit=None)


@dataclass(frozen=True)
class LawOption:
    """A setting of one law's structure (not a tuned gain), an optional gain-file field.

    name: the gain file's top-level key, allowed only with a controller that declares it.
    unit: its unit, the same for either drive (it must not multiply into the command).
    admissible: (lower, upper) a file may hold, inclusive.
    default: the value of a file without the key: the law of today, bit for bit.
    """

    name: str
    unit: str
    admissible: tuple[float, float]
    default: float = 0.0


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
    law_options: its LawOptions; pack takes each as a keyword argument of its name, and is
        called without it for the default.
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
    law_options: tuple[LawOption, ...] = ()

    def law_option(self, name: str) -> LawOption | None:
        """Its LawOption `name`, None if it declares none of that name."""
        return next((o for o in self.law_options if o.name == name), None)

    def gains_for(self, command: str) -> tuple[GainSpec, ...]:
        """The gains' units and bounds for a drive taking `command`."""
        return tuple(g.for_command(command) for g in self.gains)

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

"""Plant corners: the parameters we know only roughly, each moved to the edge of its range.

J_d, K_s, K_d by +-30 % and the actuator's inertia J_a by x1.3 (a heavier surface than the one
identified), one at a time. The controller keeps its model of the nominal plant
(`SimSetup.on`): a corner is the plant the bench really is, not one the controller knows.
K1 = K_s K_d / (N J_d), the loop gain, moves by x0.7..x1.43 across them; the gain margin scan
(elsd/sim/margin.py) covers any combination beyond, by scaling K_d alone. For a torque drive
K_d is not in the loop (K1 = K_s k_T / (N J_d)): its corners move the drive's torque gain k_T
instead (`torque_gain`, the motor torque per unit of target), by the same spread.
"""
from __future__ import annotations

from dataclasses import replace

from plant_emulator.params import ARMATURE_VOLTAGE, DRIVE_GAIN_FIELD, PlantParams

SPREAD = 0.3                      # +-30 % on J_d, K_s and the drive's gain (K_d or torque_gain)
J_A_FACTOR = 1.3                  # the actuator's inertia only grows (a heavier control surface)


def corner_fields(command: str = ARMATURE_VOLTAGE) -> tuple[str, str, str]:
    """The fields moved by SPREAD for a drive taking `command`."""
    return "J_d", "K_s", DRIVE_GAIN_FIELD[command]


def corners(params: PlantParams, nominal: bool = True,
            command: str = ARMATURE_VOLTAGE) -> dict[str, PlantParams]:
    """{name: params}, e.g. "J_d x0.7"; "nominal" first when asked for."""
    out = {"nominal": params} if nominal else {}
    for name in corner_fields(command):
        for factor in (1.0 - SPREAD, 1.0 + SPREAD):
            out[f"{name} x{factor:g}"] = replace(params, **{name: getattr(params, name) * factor})
    out[f"J_a x{J_A_FACTOR:g}"] = replace(params, J_a=params.J_a * J_A_FACTOR)
    return out

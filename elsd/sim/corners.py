"""Plant corners: the parameters we know only roughly, each moved to the edge of its range.

J_d, K_s, K_d by +-30 % and the actuator's inertia J_a by x1.3 (a heavier surface than the one
identified), one at a time. The controller keeps its model of the nominal plant
(`SimSetup.on`): a corner is the plant the bench really is, not one the controller knows.
K1 = K_s K_d / (N J_d), the loop gain, moves by x0.7..x1.43 across them; the gain margin scan
(elsd/sim/margin.py) covers any combination beyond, by scaling K_d alone. For a torque drive
K_d is not in the loop (K1 = K_s k_T / (N J_d)): its corners move the drive's torque gain k_T
instead (`torque_gain`, the motor torque per unit of target), by the same spread.

A parameter file from an identification gives its estimates a `std` (plant_emulator.params
load_uncertainty): a corner field with one sits at value x (1 -+ s), s = SIGMAS x std / value
but at least MODEL_FLOOR (docs/model.md §15, "Corners from an identification"); one without
keeps SPREAD. J_a's corner is the test article's, not the identification's: it stays.

Joint corners and a Monte Carlo sample (issue 19): the single corners miss the plants where
the errors add up. `joint_corners` moves J_d, K_s, the drive's gain and J_a together, all 2^4
combinations at +-s (s = 0.2: K1 x 0.53..1.8; s = 0.3: K1 x 0.38..2.41); J_a moves both ways
here, by the same s (the issue's joint box). `monte_carlo` draws n plants with independent
factors within +-s (uniform, or normal of sigma s / SIGMAS clipped to +-s), from a seed: the
same seed, the same plants. In both, a field with a `std` in the parameter file takes its
identified spread (`spreads`) in place of s, as the single corners do; J_a keeps s.

A drive-gain corner is a motor with another torque constant (`moved`): its current ratings
hold, so its torque ratings move with it. The DBC drive's K_d x f makes T_m_nominal and T_m_max
x f (the command limit T_m_max / K_d, the drive's current limit, stays 17.5 V; the I2t's
threshold on the command stays put, as the margin scan's K_d x g does); a torque drive's
torque_gain x f makes T_m_nominal x f (its target is already the current: the clamp on it
holds). So a weaker motor has its own, smaller envelope (elsd.scenario.envelope_amplitude of
the corner), the one its bench's identified file would give (docs/model.md section 6).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import itertools

import numpy as np

from plant_emulator.params import ARMATURE_VOLTAGE, DRIVE_GAIN_FIELD, FIELD_PATHS, PlantParams

SPREAD = 0.3                      # +-30 % on J_d, K_s and the drive's gain (K_d or torque_gain)
J_A_FACTOR = 1.3                  # the actuator's inertia only grows (a heavier control surface)
SIGMAS = 3.0                      # an identified field's corners at +-3 sigma (99.7 % of a normal)
MODEL_FLOOR = 0.05                # ... but never nearer than +-5 %: the model's own error


# the torque ratings that move with a drive-gain corner, per drive-gain field (see the docstring)
RATINGS_WITH_GAIN = {"K_d": ("T_m_nominal", "T_m_max"), "torque_gain": ("T_m_nominal",)}


def moved(params: PlantParams, factors: Mapping[str, float]) -> PlantParams:
    """params with each field in `factors` x its factor, and a drive gain's torque ratings
    (RATINGS_WITH_GAIN) x the gain's factor."""
    changes = {name: getattr(params, name) * float(f) for name, f in factors.items()}
    for gain, ratings in RATINGS_WITH_GAIN.items():
        if gain in factors:
            changes.update({r: getattr(params, r) * float(factors[gain]) for r in ratings})
    return replace(params, **changes)


def corner_fields(command: str = ARMATURE_VOLTAGE) -> tuple[str, str, str]:
    """The fields moved by SPREAD (or by their uncertainty) for a drive taking `command`."""
    return "J_d", "K_s", DRIVE_GAIN_FIELD[command]


def spreads(params: PlantParams, command: str = ARMATURE_VOLTAGE,
            uncertainty: Mapping[str, float] | None = None) -> dict[str, float]:
    """{field: s}, the corners of each corner field at value x (1 -+ s): SPREAD without a std in
    `uncertainty`, else max(SIGMAS x std / value, MODEL_FLOOR). ValueError (naming the field)
    when s reaches 1: the lower corner would be no plant at all."""
    out = {}
    for name in corner_fields(command):
        std = (uncertainty or {}).get(name)
        if std is None:
            out[name] = SPREAD
            continue
        value = getattr(params, name)
        s = max(SIGMAS * std / value, MODEL_FLOOR)
        if s >= 1.0:
            raise ValueError(f"field '{FIELD_PATHS[name]}.std' = {std:g}: {SIGMAS:g} sigma is {s * 100:.0f} % of "
                             f"the value {value:g}, a corner at or below 0: the runs do not determine "
                             f"{name} (identify it again, or drop its std for the +-{SPREAD * 100:.0f} % corners)")
        out[name] = s
    return out


def corners(params: PlantParams, nominal: bool = True, command: str = ARMATURE_VOLTAGE,
            uncertainty: Mapping[str, float] | None = None) -> dict[str, PlantParams]:
    """{name: params}, e.g. "J_d x0.7"; "nominal" first when asked for."""
    out = {"nominal": params} if nominal else {}
    for name, s in spreads(params, command, uncertainty).items():
        for factor in (1.0 - s, 1.0 + s):
            out[f"{name} x{factor:.4g}"] = moved(params, {name: factor})
    out[f"J_a x{J_A_FACTOR:g}"] = replace(params, J_a=params.J_a * J_A_FACTOR)
    return out


def describe(params: PlantParams, command: str = ARMATURE_VOLTAGE,
             uncertainty: Mapping[str, float] | None = None) -> str:
    """Where the corners are and why, one line: "J_d x0.91/x1.09 (3 sigma = 9 %), K_s x0.95/x1.05
    (3 sigma = 0.3 % < floor 5 %), K_d x0.7/x1.3 (no std: +-30 %), J_a x1.3 (the test article's)"."""
    parts = []
    for name, s in spreads(params, command, uncertainty).items():
        std = (uncertainty or {}).get(name)
        if std is None:
            why = f"no std: +-{SPREAD * 100:.0f} %"
        else:
            sig = SIGMAS * std / getattr(params, name)
            why = f"{SIGMAS:g} sigma = {sig * 100:.3g} %"
            if sig < MODEL_FLOOR:
                why += f" < floor {MODEL_FLOOR * 100:.0f} %"
        parts.append(f"{name} x{1.0 - s:.4g}/x{1.0 + s:.4g} ({why})")
    parts.append(f"J_a x{J_A_FACTOR:g} (the test article's)")
    return ", ".join(parts)


JOINT_SPREADS = (0.2, 0.3)          # the issue's joint boxes: the tracking targets' and the stability one's
MC_DISTRIBUTIONS = ("uniform", "normal")


def joint_spreads(params: PlantParams, s: float, command: str = ARMATURE_VOLTAGE,
                  uncertainty: Mapping[str, float] | None = None) -> dict[str, float]:
    """{field: spread} of the joint box at +-s: J_d, K_s, the drive's gain and J_a at s, except a
    field with a std in `uncertainty`, which keeps its identified spread (`spreads`). ValueError
    unless 0 < s < 1."""
    if not 0.0 < s < 1.0:
        raise ValueError(f"joint spread must be in (0, 1), got {s!r}")
    identified = spreads(params, command, uncertainty)
    out = {name: (identified[name] if (uncertainty or {}).get(name) is not None else s)
           for name in corner_fields(command)}
    out["J_a"] = s
    return out


def joint_corners(params: PlantParams, s: float = 0.2, command: str = ARMATURE_VOLTAGE,
                  uncertainty: Mapping[str, float] | None = None) -> dict[str, PlantParams]:
    """{name: params} of the 2^4 vertices of the joint box (joint_spreads), each field at
    x (1 - s) or x (1 + s): "J_d x0.8 K_s x1.2 K_d x0.8 J_a x1.2" (fields in corner_fields
    order, then J_a; the first field slowest)."""
    sp = joint_spreads(params, s, command, uncertainty)
    out = {}
    for signs in itertools.product((-1.0, 1.0), repeat=len(sp)):
        factors = {name: 1.0 + sign * sp[name] for name, sign in zip(sp, signs)}
        out[" ".join(f"{n} x{f:.4g}" for n, f in factors.items())] = moved(params, factors)
    return out


def monte_carlo(params: PlantParams, n: int, seed: int, s: float = 0.3, distribution: str = "uniform",
                command: str = ARMATURE_VOLTAGE,
                uncertainty: Mapping[str, float] | None = None) -> dict[str, PlantParams]:
    """{name: params} of n plants drawn with numpy's default_rng(seed): each field of the joint
    box (joint_spreads) moved by an independent factor 1 + d, d within +-spread, uniform or
    normal (sigma = spread / SIGMAS, clipped to +-spread). Names "mc<seed>-<i>", i from 0: the
    same (n, seed, s, distribution) gives the same plants under the same names, and a larger n
    keeps the first ones."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"Monte Carlo sample size must be a whole number >= 1, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"Monte Carlo seed must be a whole number >= 0, got {seed!r}")
    if distribution not in MC_DISTRIBUTIONS:
        raise ValueError(f"Monte Carlo distribution must be one of {', '.join(MC_DISTRIBUTIONS)}, "
                         f"got {distribution!r}")
    sp = joint_spreads(params, s, command, uncertainty)
    width = np.array(list(sp.values()))
    rng = np.random.default_rng(seed)
    out = {}
    for i in range(n):          # one row per plant, drawn in order: a larger n keeps the first ones
        if distribution == "uniform":
            d = rng.uniform(-1.0, 1.0, width.size) * width
        else:
            d = np.clip(rng.normal(0.0, 1.0, width.size) * width / SIGMAS, -width, width)
        out[f"mc{seed}-{i}"] = moved(params, dict(zip(sp, 1.0 + d)))
    return out


def k1_factor(nominal: PlantParams, plant: PlantParams, command: str = ARMATURE_VOLTAGE) -> float:
    """The plant's loop gain K1 = K_s K_d / (N J_d) (a torque drive's: K_s k_T / (N J_d)) over
    the nominal plant's."""
    g = DRIVE_GAIN_FIELD[command]

    def k1(p: PlantParams) -> float:
        return p.K_s * getattr(p, g) / (p.N * p.J_d)

    return k1(plant) / k1(nominal)

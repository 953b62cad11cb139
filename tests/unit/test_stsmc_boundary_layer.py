"""The STSMC's boundary layer (gain-file field boundary_layer_nm_s): the law inside and outside
it, the loop it makes of a too-strong plant, and the field's refusals.

docs/measurements/issue19-margin.md has the derivation: sqrt(|s|) and sgn(s) have an infinite
local gain at s = 0, so with the 1 ms transport delay the loop always holds a limit cycle near
the phase crossover (84 Hz), its amplitude growing with K1; inside |s| < phi the layer makes the
switching part linear (Y1 s / sqrt(phi), Y2 s / phi), so below the linear loop's margin there is
no cycle at all.
"""
from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
import yaml

from elsd.control import Controller, ControlOptions, coefficients
from elsd.control import stsmc
from elsd.gains import default_gain_path, load_gain_file, write_gain_file
from elsd.schema import ConfigError
from elsd.scenario import get_scenario
from elsd.sim.corners import joint_corners
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.sim.margin import OSC_HZ, high_passed_rms, rated_setups, stability
from plant_emulator.params import load_params
from tests.support.issue11_gains import issue11_stsmc

P = load_params()
MODEL = P.loading_model()
DT = 1e-3
GAINS = {"q": 100.0, "Y1": 0.05, "Y2": 0.5}
PHI = 3e4
BL = stsmc.BOUNDARY_LAYER


def law(phi: float | None, s_target: float):
    """One step of the law at rest (T = T' = 0, the SVF started on 0) with the error rate
    T_ref' = s_target and e = 0: s = s_target. (u, the integral after the step)."""
    options = ControlOptions() if phi is None else ControlOptions(law_options=((BL, phi),))
    c = Controller("stsmc", GAINS, MODEL, 150.0, DT, options=options)
    u = c.step(0.0, 0.0, s_target, 0.0)
    return u, c.state[stsmc.S_INT]


def u_equ(s):
    return GAINS["q"] * s / MODEL[0]        # q e' / K1 with e' = s, T = T' = 0


@pytest.mark.parametrize("s", [-5e4, -3e4 - 1.0, -10.0, 0.0, 1e-3, 250.0, 2.9e4, 3e4, 7e4])
def test_without_the_layer_the_law_is_the_square_root_law_bit_for_bit(s):
    u, integral = law(None, s)
    sgn = np.sign(s)
    assert u == u_equ(s) + GAINS["Y1"] * math.sqrt(abs(s)) * sgn
    assert integral == GAINS["Y2"] * sgn * DT
    # phi = 0 in the file is the same law
    assert law(0.0, s) == (u, integral)


@pytest.mark.parametrize("s", [-2.5e4, -100.0, -1e-3, 1e-3, 1.0, 2e4])
def test_inside_the_layer_the_switching_part_is_linear_in_s(s):
    u, integral = law(PHI, s)
    assert u == pytest.approx(u_equ(s) + GAINS["Y1"] * s / math.sqrt(PHI), rel=1e-12)
    assert integral == pytest.approx(GAINS["Y2"] * s / PHI * DT, rel=1e-12)
    # the sqrt law's gain there is Y1 / sqrt(|s|): far above the layer's Y1 / sqrt(phi) near 0
    if abs(s) < 100.0:
        assert abs(law(None, s)[0] - u_equ(s)) > 10.0 * abs(u - u_equ(s))


@pytest.mark.parametrize("s", [-9e4, -PHI, PHI, 3.0001e4, 1e5])
def test_outside_the_layer_and_on_its_edge_the_law_is_unchanged(s):
    assert law(PHI, s) == pytest.approx(law(None, s), rel=1e-12)


def test_the_layer_is_continuous_at_its_edge():
    below, above = law(PHI, PHI * (1 - 1e-9)), law(PHI, PHI * (1 + 1e-9))
    assert below[0] == pytest.approx(above[0], rel=1e-7)
    assert below[1] == pytest.approx(above[1], rel=1e-7)


def test_the_coefficients_refuse_a_negative_or_unknown_law_option():
    with pytest.raises(ValueError, match="boundary_layer must be a finite number >= 0"):
        coefficients("stsmc", GAINS, MODEL, 150.0, DT, options=ControlOptions(law_options=((BL, -1.0),)))
    with pytest.raises(ValueError, match="boundary_layer_nm_s is not an option of the pid law"):
        coefficients("pid", (1.0, 0.0, 0.0), MODEL, 150.0, DT, options=ControlOptions(law_options=((BL, 1.0),)))


# --- the loop: issue 11's robust STSMC (the shipped file before the margin tune) on a plant
# K1 x 2.41 stronger -------------------------------------------------------------------------

def _shipped(phi: float | None):
    gf = issue11_stsmc()
    options = gf.options if phi is None else replace(gf.options, law_options=((BL, phi),))
    return gf, SimSetup(get_scenario("rated-sine-1hz"), P, gf.period_s, options=options,
                        command=gf.command_quantity)


def _cycle_rms(setup, gf, g: float) -> float:
    """The error's RMS above OSC_HZ over the second half of a 10 s rated 1 Hz run, the plant's
    K_d x g (protections off: the loop's, not the bench's)."""
    s = replace(setup.on(replace(P, K_d=P.K_d * g, T_m_max=P.T_m_max * g)), protect=False,
                scenario=setup.scenario.with_(duration_s=10.0))
    run = simulate_fast(s, gf.controller, gf.gains)
    assert not run.tripped
    return high_passed_rms(run.error[run.error.size // 2:], s.dt, OSC_HZ)


def test_without_the_layer_the_limit_cycle_grows_with_k1_and_with_it_there_is_none():
    """Measured (this tree): without the layer the content above 30 Hz is 0.30, 0.88, 3.84 N.m
    rms at K1 x 1, 1.4, 2 (the sqrt's cycle, there on the nominal plant, its amplitude growing
    with the loop gain; 11.7 N.m at x 2.41); with phi = 3e4 N.m/s it is 0.056-0.075 N.m (the
    forced response) from K1 x 1 to x 2.41."""
    gf, plain = _shipped(None)
    without = [_cycle_rms(plain, gf, g) for g in (1.0, 1.4, 2.0)]
    assert without[0] > 0.2 and without[1] > 2.0 * without[0] and without[2] > 3.0 * without[1]
    _, layered = _shipped(PHI)
    with_layer = [_cycle_rms(layered, gf, g) for g in (1.0, 1.7, 2.41)]
    assert max(with_layer) < min(0.1, without[0] / 3.0)


def test_the_joint_30_percent_corner_k1_x2_41_is_stable_with_the_layer_and_not_without():
    strong = joint_corners(P, 0.3)["J_d x0.7 K_s x1.3 K_d x1.3 J_a x0.7"]        # K1 x 2.41
    gf, plain = _shipped(None)
    why = stability(rated_setups(plain.on(strong))["rated-sine-1hz"], gf.controller, gf.gains)
    assert why is not None and why.startswith("limit cycle")
    _, layered = _shipped(PHI)
    for name in ("rated-sine-1hz", "rated-random"):
        assert stability(rated_setups(layered.on(strong))[name], gf.controller, gf.gains) is None


# --- the gain-file field -----------------------------------------------------------------

def _document(**changes):
    doc = yaml.safe_load(default_gain_path("stsmc_gwo").read_text())
    doc = copy.deepcopy(doc)
    doc.update(changes)
    return doc


def _load(tmp_path, doc):
    path = tmp_path / "gains.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_gain_file(path)


def test_a_file_without_the_field_has_today_options_and_one_with_it_round_trips(tmp_path):
    shipped = load_gain_file(default_gain_path("stsmc_gwo"))
    assert shipped.law_options is None and shipped.options.law_options == ()
    assert "law_options" not in repr(shipped.options)          # campaign digests unchanged
    gf = _load(tmp_path, _document(**{BL: 30000.0}))
    assert gf.law_options == {BL: 30000.0}
    assert gf.options.law_options == ((BL, 30000.0),)
    assert replace(gf.options, law_options=()) == shipped.options
    write_gain_file(tmp_path / "again.yaml", gf)
    assert load_gain_file(tmp_path / "again.yaml") == gf
    # 0 is the default: the same options as a file without the field
    assert _load(tmp_path, _document(**{BL: 0})).options == shipped.options


@pytest.mark.parametrize("value, words", [
    (-1.0, ["'boundary_layer_nm_s' = -1", "[0, 1e+06] N*m/s"]),
    (2e6, ["'boundary_layer_nm_s' = 2e+06", "[0, 1e+06] N*m/s"]),
    ("3e4", ["'boundary_layer_nm_s'", "number", "N*m/s"]),
    (True, ["'boundary_layer_nm_s'", "number"]),
    (float("nan"), ["'boundary_layer_nm_s'", "finite"]),
])
def test_the_field_out_of_range_or_not_a_number_is_one_clear_error(tmp_path, value, words):
    with pytest.raises(ConfigError) as info:
        _load(tmp_path, _document(**{BL: value}))
    text = str(info.value)
    assert str(tmp_path / "gains.yaml") in text and "\n" not in text
    assert all(w in text for w in words), text


def test_the_field_is_refused_for_a_law_that_does_not_declare_it(tmp_path):
    doc = yaml.safe_load(default_gain_path("pid_gwo").read_text())
    doc[BL] = 1e4
    with pytest.raises(ConfigError, match="field 'boundary_layer_nm_s' is allowed only with controller stsmc, "
                                          "got controller 'pid'"):
        _load(tmp_path, doc)

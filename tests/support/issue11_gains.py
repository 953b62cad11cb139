"""The robust GWO-STSMC of issue 11 (elsd/data/gains/stsmc_gwo.yaml up to b096580), kept as test
data (tests/data/gains/SOURCES.md): the tests that show what issue 19's margin tune removed (the
84 Hz limit cycle on the K1 x 2.41 corners, the boundary layer's effect on it) and the Kalman
files built on its gains run it."""
from pathlib import Path

from elsd.gains import load_gain_file

ISSUE_11_STSMC = Path(__file__).parents[1] / "data" / "gains" / "stsmc_gwo_issue11.yaml"


def issue11_stsmc():
    return load_gain_file(ISSUE_11_STSMC, expect_controller="stsmc")

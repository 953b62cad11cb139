"""The robust GWO files of issue 11 (elsd/data/gains/stsmc_gwo.yaml and pid_gwo.yaml up to
b096580), kept as test data (tests/data/gains/SOURCES.md): the tests that show what issue 19's
margin tunes removed (the STSMC's 84 Hz limit cycle on the K1 x 2.41 corners, the boundary
layer's effect on it, the PID's margin below 2 on the 10 s rated runs) and the Kalman files
built on those tunes run them."""
from pathlib import Path

from elsd.gains import load_gain_file

ISSUE_11_STSMC = Path(__file__).parents[1] / "data" / "gains" / "stsmc_gwo_issue11.yaml"
ISSUE_11_PID = ISSUE_11_STSMC.with_name("pid_gwo_issue11.yaml")


def issue11_stsmc():
    return load_gain_file(ISSUE_11_STSMC, expect_controller="stsmc")


def issue11_pid():
    return load_gain_file(ISSUE_11_PID, expect_controller="pid")

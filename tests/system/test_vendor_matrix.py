"""The compatibility matrix (issue 17): the daemon against drives it did not write.

Each public vendor EDS of tests/data/eds/ (tests/support/vendor_eds.py) is both the daemon's
`drive.eds` (with the `drive:` fallbacks the entry names) and the object dictionary the strict
emulated drive carries, so the start-up meets that vendor's objects, access types, default
PDOs, SYNC counter rule and units. Per EDS: the configuration loads, the SDO start-up succeeds
and reports what it did, no SDO frame follows the NMT start, and a lock-step closed-loop run
has the shipped EDS's IAE to 1 % on the same profile (on the host: in the TCG guest, on a real
vcan, a short run checks the start-up and the frames). docs/operations.md tables the result.
"""
from __future__ import annotations

import pytest
import yaml

from elsd.daemon.config import load_config
from elsd.protocol import cia402
from tests.support.buses import fresh_bus
from tests.support.rig import LOGIC_PERIOD_S, Rig, stale_periods
from tests.support.side_by_side import shared_run
from tests.support.timing import skip_if_the_machine_cannot_hold_real_time
from tests.support.vendor_eds import VENDOR_EDS

pytestmark = pytest.mark.slow

DURATION_S = 2.0        # two periods of the 1 Hz profile
IAE_REL = 0.01          # the target: within 1 % of the shipped EDS's run
# Slow motion: the daemon's answer window x TIME_SCALE. A sample the controller steps on stale
# (an answer late behind a stall of the shared host) moves this STSMC's IAE by several % (4.94
# to 5.58 N*m*s for three runs of the shipped EDS at x1 on a loaded host, 1..3 stale samples
# each), more than the 1 % the matrix compares at.
TIME_SCALE = 5.0
STALE_ATTEMPTS = 4
SHIPPED = "shipped"
VENDOR = {v.file.removesuffix(".eds"): v for v in VENDOR_EDS}
DRIVES = {SHIPPED: (cia402.default_eds_path(), {})} | {
    name: (str(v.path), dict(v.config)) for name, v in VENDOR.items()}


def slow_motion(bus) -> float:
    """The daemon's time scale: x TIME_SCALE on the host; the TCG guest's own (x20) is slower."""
    return max(bus.time_scale, TIME_SCALE)


def duration_s(bus) -> float:
    """The host compares IAEs over DURATION_S; the guest, whose subject is the start-up and the
    frames on a real vcan (its IAE is not compared), runs a quarter period of the profile."""
    return DURATION_S if bus.time_scale == 1.0 else 0.25


def lock_step_run(tmp_path, bus, eds: str, config: dict) -> dict:
    """One autostarted lock-step run of the rig's profile with `eds` on both sides; the
    daemon's summary (the run must complete). A run in which the controller stepped on a stale
    sample (an answer later than the slowed window: the shared host stalled) is another closed
    loop than the reference's: it is run again, up to STALE_ATTEMPTS times, and when every
    run was, a skip with the figures if the machine cannot hold real time (tests/support/timing.py)."""
    spoilt = []
    for attempt in range(STALE_ATTEMPTS):
        folder = tmp_path / f"attempt{attempt}"
        folder.mkdir()
        with Rig(folder, fresh_bus(bus, attempt), emulator={"mode": "lock-step", "drive": {"eds": eds}},
                 daemon={"drive": {"eds": eds, **config},
                         "realtime": {"time_scale": slow_motion(bus)}},
                 drive="cia402") as rig:
            rig.start_daemon("--autostart", "--profile", "rated-sine-1hz",
                             "--duration", f"{duration_s(bus):g}")
            status = rig.wait_exit(duration_s(bus) * slow_motion(bus) + 120)
            summary = rig.summary()
        assert status == 0, summary.get("fault")
        assert summary["runs"][0]["outcome"] == "completed"
        if not stale_periods(summary):
            return summary
        spoilt.append(f"{stale_periods(summary)} stale samples")
        print(f"\nattempt {attempt}: {spoilt[-1]} (the host stalled); again")
    skip_if_the_machine_cannot_hold_real_time(LOGIC_PERIOD_S * TIME_SCALE * bus.time_scale, spoilt)
    pytest.fail(f"every one of {STALE_ATTEMPTS} runs stepped on stale samples: the host cannot "
                f"hold even x{TIME_SCALE:g} slow motion now")


@pytest.fixture(scope="module")
def reference_iae(tmp_path_factory) -> dict:
    """The shipped EDS's IAE per bus (filled by the first test that needs it)."""
    return {}


@pytest.fixture(scope="module")
def matrix_runs() -> dict:
    """On the host's unix bus, every drive's run (the shipped EDS's and each vendor's), started
    together by the first test that needs one (tests/support/side_by_side.py: 10 s each at x5,
    paced by the slow motion, not the CPU); on vcan0 each alone."""
    return {}


def matrix_run(matrix_runs: dict, tmp_path_factory, bus, name: str) -> dict:
    """The summary of `name`'s lock_step_run (its skip or failure raised here)."""
    return shared_run(matrix_runs, DRIVES if bus.time_scale == 1.0 else [name],
                      lambda n, b: lock_step_run(tmp_path_factory.mktemp(n), b, *DRIVES[n]), bus, name)


def shipped_iae(reference_iae: dict, matrix_runs: dict, tmp_path_factory, bus) -> float:
    if bus.interface not in reference_iae:
        summary = matrix_run(matrix_runs, tmp_path_factory, bus, SHIPPED)
        reference_iae[bus.interface] = summary["runs"][0]["iae_nm_s"]
    return reference_iae[bus.interface]


@pytest.mark.parametrize("name", list(DRIVES))
def test_the_config_loads_with_the_fallbacks_the_matrix_names(tmp_path, name):
    eds, config = DRIVES[name]
    path = tmp_path / "elsd.yaml"
    path.write_text(yaml.safe_dump({"drive": {"protocol": "cia402", "eds": eds, **config}}))
    drive = load_config(path).drive
    assert drive.protocol == "cia402" and str(drive.eds_path) == eds


@pytest.mark.parametrize("name", [n for n in DRIVES if n != SHIPPED])
def test_a_vendor_drive_starts_up_and_runs_the_shipped_drives_closed_loop(
        tmp_path_factory, bus_under_test, reference_iae, matrix_runs, name):
    eds, config = DRIVES[name]
    summary = matrix_run(matrix_runs, tmp_path_factory, bus_under_test, name)
    cia = summary["frames"]["cia402"]
    assert cia["sdo_after_nmt_start"] == {"requests": 0, "responses": 0}
    assert cia["first_emcy"] is None, cia["first_emcy"]
    startup = summary["drive"]["cia402"]["startup"]
    assert startup["scales"]["torque_nm_per_raw"] == pytest.approx(0.1)    # 0.1 % of 100 N*m
    outcomes = {e["object"]: e["outcome"] for e in startup["entries"]}
    for field, index in (("rated_torque_nm", 0x6076), ("max_torque_nm", 0x6072)):
        # the fallback stands in where the drive lacks the object, and only there
        expected = {"from config"} if index in VENDOR[name].absent_optional else \
            {"read", "unchanged", "written"}
        assert outcomes[f"0x{index:04X}"] in expected, (field, outcomes)
    if "velocity_unit" in config:
        assert "drive.velocity_unit" in startup["units"]["velocity"], startup["units"]
    if bus_under_test.time_scale == 1.0:
        iae = summary["runs"][0]["iae_nm_s"]
        reference = shipped_iae(reference_iae, matrix_runs, tmp_path_factory, bus_under_test)
        print(f"\n{name}: IAE {iae:.6f} N*m*s, the shipped EDS's {reference:.6f}")
        assert iae == pytest.approx(reference, rel=IAE_REL)

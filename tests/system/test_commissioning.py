"""Issue 18's loop, as docs/operations.md "Commissioning a bench" writes it, on a bench the test
parameterises (tests/support/commission.py: off nominal by up to 30 %, a strain-gauge sensor's
noise; lock-step on the loopback bus, the daemon in slow motion):

1. the identification runs with the shipped gains (ident-chirp, ident-multisine) and a held-out
   rated sine;
2. `elsd identify` on them: J_d, K_s, K_d, B_d within 3 % of the bench's values, F_c within 20 %,
   held-out NRMSE <= 5 %, each identified entry with its std;
3. `elsd tune --params identified.yaml --set robust-1hz` (a small pack here: the loop, not the
   gains' quality, is the subject; docs/results.md has the full tune's figures);
4. the dwell on the bench with those gains and the identified plant in the daemon's
   configuration, and `elsd report` on its run: its figures agree with `elsd experiment
   bandwidth`'s per-frequency runs offline, on the bench's true plant with the same gains and
   the identified model in the controller, as the daemon had (1 %, 0.5 deg).
"""
from __future__ import annotations

import json
import time

import pytest
import yaml

from elsd.commission.report import max_difference
from elsd.experiments import configured, frequency_point
from elsd.scenario import RATED_RAMP_S, rated_sine
from elsd.sim.engine import SimSetup
from elsd.gains import load_gain_file
from plant_emulator.params import load_params
from tests.support.commission import bench_params, bench_run, elsd
from tests.support.side_by_side import outcome, private_hub, together

AMPLITUDE_PCT, PHASE_DEG = 1.0, 0.5
PERIOD_S = 0.001            # the shipped period: the shipped gains run the identification
DWELL = "dwell-quick"


@pytest.mark.slow
def test_the_commissioning_loop_identifies_tunes_and_reports_on_a_bench_it_was_not_given(
        tmp_path, bus_under_test):
    if bus_under_test.time_scale != 1.0:
        pytest.skip("host only: lock-step in slow motion at 1 kHz")
    bench = bench_params(tmp_path / "bench_params.yaml")
    truth = load_params(bench)

    # 1. the identification runs, two at a time, each on a hub of its own (independent runs paced
    # by the daemon's slow motion: tests/support/side_by_side.py): the chirp beside the held-out
    # run, then beside the multisine
    runs = together({name: (lambda name=name, profile=profile, duration=duration: bench_run(
        tmp_path / name, private_hub(bus_under_test, name), bench, profile, duration, period_s=PERIOD_S))
        for name, profile, duration in (("chirp", "ident-chirp", 8.0), ("holdout", "rated-sine-1hz", 3.0),
                                        ("multisine", "ident-multisine", 8.0))})
    chirp, multisine, holdout = (outcome(runs[name]) for name in ("chirp", "multisine", "holdout"))

    # 2. identify
    identified = tmp_path / "identified.yaml"
    t0 = time.monotonic()
    done = elsd("identify", chirp, multisine, "--holdout", holdout, "--out", identified)
    identify_s = time.monotonic() - t0
    assert done.returncode == 0, done.stderr
    found = load_params(identified)
    errors = {name: getattr(found, name) / getattr(truth, name) - 1.0
              for name in ("J_d", "K_s", "K_d", "B_d", "F_c")}
    print(f"\n{done.stdout}\nelsd identify {identify_s:.1f} s; relative errors "
          + ", ".join(f"{k} {v * 100:+.2f} %" for k, v in errors.items()))
    for name in ("J_d", "K_s", "K_d", "B_d"):
        assert abs(errors[name]) <= 0.03, (name, errors)
    assert abs(errors["F_c"]) <= 0.20, errors
    doc = yaml.safe_load(identified.read_text())
    assert 0 < doc["loading_motor"]["J_d"]["std"] < 0.03 * doc["loading_motor"]["J_d"]["value"]
    assert "std" not in doc["reducer"]["N"] and "std" not in doc["friction"]["sigma2"]
    held = [line for line in done.stdout.splitlines() if line.startswith("held-out NRMSE")]
    assert held and float(held[0].split(":")[1].strip(" %")) <= 5.0, held
    assert identified.with_suffix(".png").stat().st_size > 10_000

    # 3. the robust tune on the identified plant: its corners come from the file's std
    gains = tmp_path / "stsmc_bench.yaml"
    t0 = time.monotonic()
    done = elsd("tune", "--controller", "stsmc", "--set", "robust-1hz", "--compensation", "motion",
                "--observer", "eso", "--bounds", "q=0.0001:1000", "--agents", "6", "--iterations", "4",
                "--seed", "1", "--params", identified, "--out", gains, "--quiet")
    tune_s = time.monotonic() - t0
    assert done.returncode == 0, done.stderr
    print(f"elsd tune (6 x 4) {tune_s:.1f} s")
    tuned = load_gain_file(gains)
    assert "corners from the parameter file's std" in tuned.notes, tuned.notes
    assert tuned.plant_params_sha256 == found.digest     # the daemon runs it on the identified plant

    # 4. the dwell on the bench with those gains, and its report
    dwell = bench_run(tmp_path / "dwell", bus_under_test, bench, DWELL, 9.5,
                      daemon={"plant_params": str(identified), "controller": {"gain_file": str(gains)}},
                      period_s=PERIOD_S)
    done = elsd("report", dwell)
    assert done.returncode == 0, done.stderr
    print(done.stdout)
    report = json.loads((dwell / "report.json").read_text())
    assert not report["unmeasured"]
    # the experiment's own per-frequency runs from rest (elsd.experiments.bandwidth's), offline:
    # the identified model in the controller, the bench's true plant simulated, the dwell's
    # amplitudes (they follow the shipped ratings; the experiment's follow its params' K_s)
    tuned_entry = (tuned.controller, tuned.gains, tuned.options)
    reference = []
    for p in report["points"]:
        f, a = p["f_hz"], p["amplitude_rad"]
        setup = SimSetup(rated_sine(f, a, RATED_RAMP_S + 1.5 + max(2.0, 1.0 / f)), found, PERIOD_S).on(truth)
        reference.append({"f_hz": f, **frequency_point(*configured(setup, tuned_entry), f, 2.0)})
    diff = max_difference(report["points"], reference)
    print("\n".join(f"{r['f_hz']:g} Hz: amplitude {r['amplitude_pct']:.4f} %, phase {r['phase_deg']:.4f} deg"
                    for r in diff["rows"]))
    assert len(diff["rows"]) == len(report["frequencies_hz"])
    assert diff["amplitude_pct"] <= AMPLITUDE_PCT and diff["phase_deg"] <= PHASE_DEG, diff

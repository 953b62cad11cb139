"""Dense dual-ten screen of ONE PID gain file (the experiment's own dense_bandwidth, the other
files left out): PYTHONPATH=. python docs/measurements/issue19-pid/screen.py FILE.yaml OUT
[nominal|corners|joint|all] [FROM TO STEP] [DURATION_S]. Prints each plant's dense-rule bandwidth."""
import sys
from pathlib import Path

from elsd.cli import _plants
from elsd.experiments.dense import dense_bandwidth, dense_grid
from elsd.gains import load_gain_file
from plant_emulator.params import ARMATURE_VOLTAGE, load_params

path, out = Path(sys.argv[1]), Path(sys.argv[2])
which = sys.argv[3] if len(sys.argv) > 3 else "nominal"
freqs = dense_grid(*map(float, sys.argv[4:7])) if len(sys.argv) > 6 else None
duration = float(sys.argv[7]) if len(sys.argv) > 7 else 20.0
params = load_params(None)
gf = load_gain_file(path, expect_controller="pid", expect_command=ARMATURE_VOLTAGE)
plants = {"nominal": _plants(params, ARMATURE_VOLTAGE, False, None)}.get(which)
plants = {"nominal": None, "corners": _plants(params, ARMATURE_VOLTAGE, True, None),
          "joint": {k: v for k, v in _plants(params, ARMATURE_VOLTAGE, False, 0.2).items() if k != "nominal"},
          "all": _plants(params, ARMATURE_VOLTAGE, True, 0.2)}[which]
out.mkdir(parents=True, exist_ok=True)
res = dense_bandwidth(params, {"pid_gwo": (gf.controller, gf.gains, gf.options)}, out, frequencies=freqs,
                      duration_s=duration, plants=plants)
for plant, data in res["controllers"]["pid_gwo"]["plants"].items():
    first = data["first_failure"]
    w = (first or {}).get("first_failing_window") or {}
    print(f"{plant}: {data['bandwidth_hz']:g} Hz, {len(data['failing_frequencies_hz'])} of {len(data['points'])} fail"
          + (f"; first {first['f_hz']:g} Hz amp {w.get('amplitude_error_pct', float('nan')):+.1f} % "
             f"phase {w.get('phase_deg', float('nan')):+.1f} deg {first.get('tripped', '')}" if first else ""))
print(f"{res['wall_time_s']:.1f} s")

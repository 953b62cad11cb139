"""`elsd tune` and the plots as a user meets them (issue 9, §3 and §5): the default box gives the
project's best gains and the thesis' Table 4.4 is `--bounds thesis`; the last line compares the
result with the shipped gain file; convergence and experiment plots carry their units, keep one
colour per controller, draw the reference visibly and fit their titles.
"""
from __future__ import annotations

import subprocess
import sys

import matplotlib
import matplotlib.image as mpimg
import numpy as np
import pytest
import yaml
from matplotlib.figure import Figure

from elsd import cli
from elsd.experiments import EXPERIMENTS, LABELS
from elsd.experiments.output import CONTROLLER_COLOURS, REFERENCE, colour, plot_convergence
from elsd.gains import default_gain_path, load_gain_file
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from elsd.tune import tuner
from elsd.tune.tuner import convergence_title, cost_label
from plant_emulator.params import load_params

matplotlib.use("Agg")
P = load_params()


def tune(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "elsd.cli", "tune", *args], capture_output=True,
                          text=True, timeout=300)


# --- §3 the default box, the thesis box, the comparison with the shipped file -------------------

def test_a_nominal_tune_reaches_the_shipped_nominal_stsmc_cost_and_says_so(tmp_path):
    """The single-scenario tune on its defaults (seed fixed, so the run is reproducible): with q up
    to 1000 1/s the IAE is near the shipped nominal file's (seeds 1-6: 1.09-1.28, the file 1.235);
    Table 4.4's q <= 10 gives 1.80 (docs/model.md, "Tuning"). The shipped stsmc_gwo.yaml is a
    robust tune, so the line compares with its nominal counterpart."""
    out = tmp_path / "stsmc_gwo.yaml"
    result = tune("--controller", "stsmc", "--method", "gwo", "--seed", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    gf = load_gain_file(out)
    assert "q=[0.0001, 1000]" in gf.notes and gf.cost_value < 2.0, (gf.notes, gf.cost_value)
    shipped = load_gain_file(default_gain_path("stsmc_gwo", nominal=True))
    assert shipped.scenario == gf.scenario and shipped.robust is None
    theirs = simulate_fast(SimSetup(get_scenario(gf.scenario), P), "stsmc", shipped.gains).cost
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith(f"IAE {gf.cost_value:.4g} on rated-sine-1hz: ") and \
        f"(nominal/stsmc_gwo.yaml: IAE {theirs:.4g} evaluated now" in last, last


def test_bounds_thesis_searches_table_4_4(tmp_path):
    out = tmp_path / "g.yaml"
    assert cli.main(["tune", "--controller", "stsmc", "--bounds", "thesis", "--agents", "4",
                     "--iterations", "2", "--seed", "1", "--quiet", "--out", str(out)]) == 0
    gf = load_gain_file(out)
    assert gf.notes == "bounds q=[0.0001, 10], Y1=[0.0001, 15], Y2=[0.0001, 30]"
    assert gf.gains["q"] <= 10.0


def test_bounds_thesis_takes_overrides_after_it(tmp_path):
    out = tmp_path / "g.yaml"
    assert cli.main(["tune", "--controller", "stsmc", "--bounds", "thesis,Y2=0.001:20", "--agents", "4",
                     "--iterations", "2", "--seed", "1", "--quiet", "--out", str(out)]) == 0
    assert load_gain_file(out).notes == "bounds q=[0.0001, 10], Y1=[0.0001, 15], Y2=[0.001, 20]"


def test_the_comparison_reads_the_shipped_file_when_the_tune_ends(tmp_path, monkeypatch, capsys):
    """wt-robust or a user may replace the shipped files: the line reflects the file as it is."""
    doc = yaml.safe_load(default_gain_path("pid_gwo").read_text())
    doc["scenario"] = "rated-step"
    doc.pop("robust", None)         # a single-scenario file (the shipped one is a robust tune)
    replaced = tmp_path / "pid_gwo.yaml"
    replaced.write_text(yaml.safe_dump(doc))
    monkeypatch.setattr(tuner, "default_gain_path", lambda name, nominal=False, command=None: replaced)
    argv = ["tune", "--controller", "pid", "--agents", "4", "--iterations", "2", "--seed", "1",
            "--quiet", "--out", str(tmp_path / "g.yaml")]
    assert cli.main(argv) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == ("no shipped gain file for pid (gwo) on rated-sine-1hz to compare with: "
                    "the shipped pid_gwo.yaml was tuned on rated-step and "
                    "nominal/pid_gwo.yaml was tuned on rated-step")


def test_a_robust_tune_that_loses_its_cluster_is_one_line_exit_1_and_writes_nothing(
        tmp_path, monkeypatch, capsys):
    from elsd.campaign.executors import ClusterFault

    def lost(*args, **kwargs):
        raise ClusterFault("lost the Dask scheduler at tcp://127.0.0.1:8786 (CommClosedError)")
    monkeypatch.setattr(tuner, "tune_robust", lost)
    out = tmp_path / "g.yaml"
    argv = ["tune", "--controller", "stsmc", "--set", "robust", "--quiet", "--out", str(out)]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["elsd tune: lost the Dask scheduler at tcp://127.0.0.1:8786 (CommClosedError):"
                   " the tune stopped, no gain file written; run it again when the cluster is"
                   " back (or without --scheduler/--dask-local)"]
    assert list(tmp_path.iterdir()) == []


# --- §5 plots ---------------------------------------------------------------------------------

@pytest.fixture()
def saved_figures(monkeypatch):
    """Every figure saved while the test runs: (path, title, x label, y label, {label: line})."""
    saved = []
    original = Figure.savefig

    def savefig(fig, path, *args, **kwargs):
        original(fig, path, *args, **kwargs)
        ax = fig.axes[0]
        renderer = fig.canvas.get_renderer()
        title = ax.title.get_window_extent(renderer)
        fits = fig.bbox.x0 <= title.x0 and title.x1 <= fig.bbox.x1
        saved.append({"path": str(path), "title_fits": fits, "x": ax.get_xlabel(), "y": ax.get_ylabel(),
                      "lines": {line.get_label(): line for line in ax.get_lines()}})
    monkeypatch.setattr(Figure, "savefig", savefig)
    return saved


@pytest.mark.parametrize("metric,unit", [("iae", "[N·m·s]"), ("ise", "[N²·m²·s]"), ("itae", "[N·m·s²]")])
def test_convergence_plot_is_cost_with_its_unit_over_iteration(tmp_path, saved_figures, metric, unit):
    assert cli.main(["tune", "--controller", "pid", "--cost", metric, "--agents", "4", "--iterations", "3",
                     "--seed", "1", "--quiet", "--out", str(tmp_path / "g.yaml")]) == 0
    (figure,) = saved_figures
    assert figure["path"].endswith("g.convergence.png") and figure["title_fits"]
    assert figure["x"] == "iteration" and figure["y"] == f"best {metric.upper()} {unit}"
    (line,) = figure["lines"].values()
    assert list(line.get_xdata()) == [1, 2, 3]


def test_a_robust_convergence_plot_names_its_risk_and_marks_the_penalty_iterations(tmp_path, saved_figures):
    """A robust tune's best is a risk over the set, and while no agent is feasible it is a ranking
    penalty (RobustCost.infeasible_floor), not a cost: the plot and its CSV say which is which."""
    gf = load_gain_file(default_gain_path("pid_gwo"))
    assert gf.robust is not None and gf.robust.risk == "worst"
    history = np.array([6000.0, 5500.0, 300.0, 219.8])
    result = tuner.TuneResult(gf, history, feasible=history < 5000.0)
    tuner.write_outputs(result, tmp_path / "g.yaml")
    (figure,) = saved_figures
    assert figure["y"] == "best worst-case IAE over the set [N·m·s]" and figure["title_fits"]
    marked = figure["lines"]["no feasible agent yet (ranking penalty, not a cost)"]
    assert list(marked.get_xdata()) == [1, 2]
    rows = np.loadtxt(tmp_path / "g.convergence.csv", delimiter=",", skiprows=1)
    assert rows[:, 2].tolist() == [0, 0, 1, 1]


SHIPPED_CURVES = sorted(default_gain_path("stsmc_gwo").parent.glob("*.convergence.csv"))


def test_the_shipped_gwo_files_have_their_convergence_curves():
    assert [p.name for p in SHIPPED_CURVES] == ["pid_gwo.convergence.csv", "stsmc_gwo.convergence.csv"]


@pytest.mark.parametrize("csv", SHIPPED_CURVES, ids=[p.name for p in SHIPPED_CURVES])
def test_shipped_convergence_plots_are_drawn_from_their_csv_by_this_code(tmp_path, csv):
    name = csv.name.removesuffix(".convergence.csv")
    gains = csv.with_name(f"{name}.yaml")
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    gf = load_gain_file(gains)
    redrawn = tmp_path / "redrawn.png"
    plot_convergence(redrawn, data[:, 1], data[:, 2] == 1, convergence_title(gf), cost_label(gf))
    shipped = mpimg.imread(gains.with_name(f"{name}.convergence.png"))
    assert shipped.shape == mpimg.imread(redrawn).shape and np.array_equal(shipped, mpimg.imread(redrawn))


def test_compare_plots_keep_one_colour_per_controller_and_draw_the_reference_on_top(tmp_path, saved_figures):
    EXPERIMENTS["compare"](P, cli._load_gain_files(None), "rated", tmp_path)
    assert len(saved_figures) == 6                      # tracking and error at 1, 5, 10 Hz
    colours = {}
    for figure in saved_figures:
        assert figure["title_fits"], figure["path"]
        lines = figure["lines"]
        for label, line in lines.items():
            if label != REFERENCE:
                colours.setdefault(label, set()).add(matplotlib.colors.to_hex(line.get_color()))
        if REFERENCE in lines:
            reference = lines.pop(REFERENCE)
            assert reference.get_linestyle() not in ("-", "None")          # dashed
            assert all(reference.get_zorder() > line.get_zorder() for line in lines.values())
    assert set(colours) == set(LABELS.values())
    assert all(len(c) == 1 for c in colours.values()), colours
    assert len({next(iter(c)) for c in colours.values()}) == len(colours), "distinct colours"
    assert set(LABELS.values()) <= set(CONTROLLER_COLOURS)


def test_a_label_without_a_fixed_colour_keeps_the_first_one_it_got():
    first = colour("GWO-PID+motion (a variant)")
    assert colour("another variant") != first and colour("GWO-PID+motion (a variant)") == first
    assert first not in CONTROLLER_COLOURS.values()


def test_tune_filter_kalman_writes_a_file_that_runs_the_filter(tmp_path):
    """`elsd tune --filter kalman`: the tuned file names the filter and its noise, and loads with
    them; the Ziegler-Nichols PID (the thesis' law) refuses it."""
    out = tmp_path / "pid_kalman.yaml"
    assert cli.main(["tune", "--controller", "pid", "--filter", "kalman", "--agents", "8", "--iterations", "4",
                     "--seed", "1", "--quiet", "--out", str(out)]) == 0
    gf = load_gain_file(out)
    assert gf.options.filter == "kalman" and gf.options.kalman.sensor_noise_nm > 0.0
    run = simulate_fast(SimSetup(get_scenario(gf.scenario), P, options=gf.options), "pid", gf.gains)
    assert run.cost == pytest.approx(gf.cost_value, rel=1e-9)
    assert cli.main(["tune", "--controller", "pid", "--method", "zn", "--filter", "kalman",
                     "--out", str(tmp_path / "zn.yaml")]) == 2

"""Writing an experiment's results: JSON, Markdown tables, CSV time series, PNG plots."""
from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import numpy as np


def write_json(path: Path, data) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)


def markdown_table(header: list[str], rows: list[list]) -> str:
    def cell(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


# One colour per controller in every plot of every run, so that a reader matches curves across
# the tracking and error plots at a glance (the labels of elsd.experiments.LABELS); the reference
# is black and dashed, drawn last: on top, the curves beneath it show through its gaps.
# Any other label takes the next free colour the first time it is plotted and keeps it for the
# rest of the process (one command: one run), so that it too has one colour in every plot.
REFERENCE = "reference"
CONTROLLER_COLOURS = {"GWO-STSMC": "tab:blue", "GWO-PID": "tab:orange", "ZN-PID": "tab:green"}
_OTHER_COLOURS = ("tab:red", "tab:purple", "tab:brown", "tab:cyan", "tab:olive", "tab:pink", "tab:gray")
_colours = dict(CONTROLLER_COLOURS)


def colour(label: str) -> str:
    """The colour of `label`'s curve in every plot of this process."""
    if label not in _colours:
        _colours[label] = _OTHER_COLOURS[(len(_colours) - len(CONTROLLER_COLOURS)) % len(_OTHER_COLOURS)]
    return _colours[label]
TITLE_CHARS = 90        # a title line this long fits the 8-inch figure at font size 10


def plot(path: Path, t: np.ndarray, series: dict[str, np.ndarray], title: str, ylabel: str,
         t_max: float | None = None) -> None:
    """Time series over t [s]: controllers in their fixed colours, `reference` dashed on top."""
    fig, ax = _axes(title)
    mask = t <= t_max if t_max is not None else slice(None)
    for label, y in series.items():
        if label != REFERENCE:
            ax.plot(t[mask], np.asarray(y)[mask], label=label, linewidth=1.0, color=colour(label))
    if REFERENCE in series:
        ax.plot(t[mask], np.asarray(series[REFERENCE])[mask], label=REFERENCE, color="black",
                linestyle=(0, (4, 3)), linewidth=1.3, zorder=3)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)    # beside: hides no curve
    _save(fig, path)


def plot_convergence(path: Path, best_cost: np.ndarray, title: str, ylabel: str) -> None:
    """An optimizer's best cost after each iteration (1, 2, ...): logarithmic cost axis, since the
    first iterations fall by decades and the last ones by percent."""
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

    fig, ax = _axes(title)
    iterations = np.arange(1, len(best_cost) + 1)
    ax.plot(iterations, best_cost, marker="o", markersize=3, linewidth=1.0, color="tab:blue")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))    # 1, 2, 5, 10, 20, 50 ...
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.annotate(f"{best_cost[-1]:.4g}", (iterations[-1], best_cost[-1]), textcoords="offset points",
                xytext=(0, 6), ha="right", fontsize=9)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    _save(fig, path)


def _axes(title: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    ax.set_title(textwrap.fill(title, TITLE_CHARS), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    return fig, ax


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

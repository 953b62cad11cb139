"""summary.md and the plots of a finished campaign, from runs.parquet.

Per controller: the IAE and max |e| quantiles over the runs that did not trip, the probability
of tripping (and which protection), the worst runs with their parameters, the dual-ten pass
rate, and the distribution of the dual-ten bandwidth: for each (controller, delay, plant
sample), the highest frequency of the spec's sine scenarios up to which every one passes
(elsd.experiments.dual_ten_bandwidth, as the bandwidth experiment defines it).
"""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from elsd.experiments import dual_ten_bandwidth
from elsd.experiments.output import markdown_table

QUANTILES = (0.05, 0.5, 0.95, 0.99)
WORST = 5


def _columns(out: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    table = pq.read_table(out / "runs.parquet")
    cols = {}
    for name in table.column_names:
        col = table.column(name)
        if name == "dual_ten":
            cols[name] = np.array([-1 if v is None else int(v) for v in col.to_pylist()])
        elif name == "tripped":
            cols[name] = np.array(["" if v is None else v for v in col.to_pylist()], dtype=object)
        else:
            cols[name] = col.to_numpy(zero_copy_only=False)
    return cols


def bandwidths(spec, cols) -> dict[str, list[float]]:
    """{controller: [dual-ten bandwidth of each (delay, plant sample)]} over the spec's sine
    scenarios; empty when it has none."""
    sines = sorted({f for f in cols["frequency_hz"] if np.isfinite(f)})
    out = {}
    if not sines:
        return out
    for label in (c.label for c in spec.controllers):
        mine = cols["controller"] == label
        values = []
        for d in spec.delays:
            sel = mine & (cols["delay_periods"] == d)
            by_plant: dict[str, dict[float, bool]] = {}
            for plant, f, ok in zip(cols["plant"][sel], cols["frequency_hz"][sel], cols["dual_ten"][sel]):
                if np.isfinite(f):
                    by_plant.setdefault(plant, {})[f] = ok == 1
            values += [dual_ten_bandwidth(sines, [{"dual_ten": p.get(f, False)} for f in sines])
                       for p in by_plant.values()]
        out[label] = values
    return out


def write(spec, out: Path, executor: str) -> dict:
    cols = _columns(out)
    bw = bandwidths(spec, cols)
    lines = [f"# Campaign {Path(spec.source).name}\n",
             f"{spec.n_runs} runs: {len(spec.controllers)} controllers x {len(spec.scenarios)} scenarios "
             f"({', '.join(spec.scenarios)}) x delays {list(spec.delays)} periods x {spec.samples} plants "
             f"({spec.mode}{'' if spec.seed is None else f', seed {spec.seed}'}; varied: "
             f"{', '.join(spec.varied)}, in the parameter file's units); period {spec.period_s:g} s; "
             f"executor {executor}; spec digest {spec.digest}.\n",
             "Quantiles over the runs that did not trip; a tripped run has no IAE.\n"]
    summary = {"runs": spec.n_runs, "executor": executor, "spec_digest": spec.digest, "controllers": {}}
    for entry in spec.controllers:
        label = entry.label
        mine = cols["controller"] == label
        n = int(mine.sum())
        tripped = mine & (cols["tripped"] != "")
        ok = mine & ~tripped
        iae, emax = cols["iae"][ok], cols["max_abs_error"][ok]
        trips = Counter(cols["tripped"][tripped])
        q = {f"p{round(100 * p)}": float(np.quantile(iae, p)) if iae.size else None for p in QUANTILES}
        assessed = mine & (cols["dual_ten"] >= 0)
        s = {"runs": n, "trip_probability": int(tripped.sum()) / n, "trips": dict(trips), "iae": q,
             "iae_max": float(iae.max()) if iae.size else None,
             "max_abs_error_p95": float(np.quantile(emax, 0.95)) if emax.size else None,
             "dual_ten_pass": float(np.mean(cols["dual_ten"][assessed] == 1)) if assessed.any() else None,
             "bandwidth_hz": dict(sorted(Counter(bw.get(label, [])).items()))}
        summary["controllers"][label] = s
        lines.append(f"## {label} ({entry.controller}, compensation {entry.options.compensation}, "
                     f"observer {entry.options.observer})\n")
        trip_text = ", ".join(f"{k} {v}" for k, v in sorted(trips.items())) or "none"
        lines.append(f"- runs: {n}; tripped: {int(tripped.sum())} (probability {s['trip_probability']:.4g}; {trip_text})")
        if iae.size:
            lines.append("- IAE [N.m.s]: " + ", ".join(f"{k} {v:.4g}" for k, v in q.items())
                         + f", max {s['iae_max']:.4g}; max |e| [N.m] p95 {s['max_abs_error_p95']:.4g}")
        if s["dual_ten_pass"] is not None:
            lines.append(f"- dual-ten met in {100 * s['dual_ten_pass']:.1f} % of the sine runs that did not trip")
        if bw.get(label):
            lines.append("- dual-ten bandwidth over the sine scenarios (plants x delays): "
                         + ", ".join(f"{k:g} Hz: {v}" for k, v in s["bandwidth_hz"].items()))
        lines.append("")
        header = ["run", "scenario", "delay", "plant", *spec.varied, "IAE", "max |e|", "tripped"]

        def rows(idx):
            return [[int(cols["run"][i]), cols["scenario"][i], int(cols["delay_periods"][i]), cols["plant"][i],
                     *(float(cols[p][i]) for p in spec.varied),
                     "-" if cols["tripped"][i] else float(cols["iae"][i]),
                     "-" if cols["tripped"][i] else float(cols["max_abs_error"][i]),
                     f"{cols['tripped'][i]} at {cols['trip_time_s'][i]:.3f} s" if cols["tripped"][i] else "no"]
                    for i in idx]
        worst = np.flatnonzero(ok)[np.argsort(-cols["iae"][ok], kind="stable")[:WORST]]
        if worst.size:
            lines.append(f"Worst {worst.size} by IAE:\n\n" + markdown_table(header, rows(worst)))
        first_trips = np.flatnonzero(tripped)[:WORST]
        if first_trips.size:
            lines.append(f"Tripped (first {first_trips.size} of {int(tripped.sum())}):\n\n"
                         + markdown_table(header, rows(first_trips)))
    (out / "summary.md").write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _plots(spec, cols, bw, out)
    return summary


def _plots(spec, cols, bw, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [c.label for c in spec.controllers]
    ok = cols["tripped"] == ""
    fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
    finite = cols["iae"][ok]
    if finite.size:
        lo, hi = max(finite.min(), 1e-9), finite.max()
        edges = np.geomspace(lo, hi * 1.0001, 41) if hi > lo else np.array([lo * 0.9, lo * 1.1])
        for label in labels:
            x = cols["iae"][ok & (cols["controller"] == label)]
            ntrip = int(((cols["controller"] == label) & ~ok).sum())
            ax.hist(x, bins=edges, histtype="step", linewidth=1.4, label=f"{label} ({ntrip} tripped)")
        ax.set_xscale("log")
    ax.set_xlabel("IAE [N.m.s] (runs that did not trip)")
    ax.set_ylabel("runs")
    ax.set_title(f"IAE distribution per controller, {spec.n_runs} runs")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "iae_distribution.png")
    plt.close(fig)

    names = spec.varied
    fig, axes = plt.subplots(1, len(names), figsize=(3.4 * len(names), 3.6), dpi=110, squeeze=False, sharey=True)
    top = np.nanmax(cols["iae"]) if ok.any() else 1.0
    for ax, name in zip(axes[0], names):
        for j, label in enumerate(labels):
            mine = cols["controller"] == label
            line, = ax.plot(cols[name][mine & ok], cols["iae"][mine & ok], ".", markersize=2, alpha=0.5,
                            label=label)
            bad = mine & ~ok
            if bad.any():
                ax.plot(cols[name][bad], np.full(int(bad.sum()), top * 1.6 ** (j + 1)), "x", color=line.get_color(),
                        markersize=5)
        ax.set_yscale("log")
        ax.set_xlabel(name)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("IAE [N.m.s] (x at the top: tripped)")
    axes[0, 0].legend(fontsize=7, markerscale=4)
    fig.suptitle("Worst-case parameters: IAE against each varied parameter", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "worst_case_parameters.png")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    values = sorted({v for vs in bw.values() for v in vs})
    width = 0.8 / max(1, len(labels))
    for j, label in enumerate(labels):
        counts = Counter(bw.get(label, []))
        ax.bar(np.arange(len(values)) + j * width, [counts[v] for v in values], width, label=label)
    ax.set_xticks(np.arange(len(values)) + 0.4 - width / 2, [f"{v:g} Hz" for v in values])
    ax.set_xlabel("dual-ten bandwidth over the spec's sine scenarios")
    ax.set_ylabel("plants x delays")
    ax.set_title("Dual-ten bandwidth distribution" + ("" if values else " (the spec has no sine scenario)"))
    ax.grid(True, axis="y", alpha=0.3)
    if values:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "bandwidth_distribution.png")
    plt.close(fig)

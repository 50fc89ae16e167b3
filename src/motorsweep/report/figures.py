"""The report's figures, each as PNG and PDF, from the runs the tables selected.

Only the few runs a figure draws have an artifact downloaded (one per panel): SC-SMAPE pairs from
`eval/sc_smape_test.npz`, predictions from `eval/prediction_test.npz`. The metric-vs-window figure uses
logged metrics only. A figure that has nothing to draw is not written; its `missing` text says why.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import QuadMesh
from matplotlib.figure import Figure

from motorsweep import record
from motorsweep.metrics import draw_sc_smape
from motorsweep.models import MODELS, label
from motorsweep.report.collect import RunRecord
from motorsweep.report.tables import DIAG, FINETUNE_HINT, Table
from motorsweep.signals import SAMPLE_RATE_HZ, TARGETS, UNITS

SC_SMAPE = record.sc_smape_artifact("test")
PREDICTION = record.prediction_artifact("test")


@dataclass
class FigureResult:
    """A written (or missing) figure: files are [png, pdf]; run_ids the runs drawn; notes what was skipped."""

    key: str
    title: str
    caption: str
    files: list[Path] = field(default_factory=list)
    run_ids: list[str] = field(default_factory=list)
    missing: str = ""
    notes: list[str] = field(default_factory=list)


def _save(fig: Figure, out_dir: Path, key: str, dpi: int = 130) -> list[Path]:
    """`<key>.png` and `<key>.pdf`; the figure is freed afterwards."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [out_dir / f"{key}.png", out_dir / f"{key}.pdf"]
    for ax in fig.axes:  # histogram meshes as vectors make a slow, heavy PDF: embed them as images
        for artist in ax.collections:
            if isinstance(artist, QuadMesh):
                artist.set_rasterized(True)
    fig.savefig(files[0], dpi=dpi)
    fig.set_layout_engine("none")  # the first save laid it out; the PDF keeps those positions
    fig.savefig(files[1], dpi=dpi)
    fig.clear()
    return files


def _artifact(run_id: str, path: str, tmp: Path, roots: dict[str, str]) -> dict[str, np.ndarray] | None:
    """The arrays of a run's .npz artifact, or None when the run has none. `roots`: run id -> the run's
    artifact root where known (spares a look-up of the run in the store)."""
    from motorsweep import tracking

    try:
        local = tracking.download(run_id, path, tmp / run_id, roots.get(run_id) or None)
    except Exception:  # no such artifact (an old run, a run without that split): the figure says so
        return None
    with np.load(local, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _first_seed(runs: list[RunRecord], shared: frozenset = frozenset()) -> list[RunRecord]:
    """Runs by seed, lowest first; the seeds in `shared` before all others."""
    return sorted(runs, key=lambda r: (r.seed not in shared, r.seed if r.seed is not None else 1 << 30,
                                       -r.start_time))


def sc_smape(
    key: str, title: str, used: dict[tuple[str, str], list[RunRecord]], out_dir: Path, tmp: Path, hint: str,
    subject: str = "",
) -> FigureResult:
    """SC-SMAPE 2-D histograms, one column per target, one row per group (e.g. MSE vs TV-weighted MSE),
    from one run of each (group, target) that has `eval/sc_smape_test.npz`: the lowest seed every group
    of that target ran, so a column compares one seed's models (else each group's lowest seed, noted).
    When only some groups have runs, the title names those ("SC-SMAPE: TV-weighted MSE loss only
    (DiagBiRNN-Skip)")."""
    res = FigureResult(
        key,
        title,
        "Signal complexity of 100-sample windows of the true test signal against "
        "the SMAPE of the same window (log count per bin); one run per panel, of the lowest seed the "
        "panels of a target share.",
    )
    seeds_of: dict[str, list[set]] = {}
    for (_, target), runs in used.items():
        if runs:
            seeds_of.setdefault(target, []).append({r.seed for r in runs if r.seed is not None})
    shared = {target: frozenset(set.intersection(*seeds)) for target, seeds in seeds_of.items()}
    pairs: dict[str, list[tuple[str, Any, Any]]] = {}
    picked: dict[str, dict[str, Any]] = {}
    for (group, target), runs in used.items():
        for run in _first_seed(runs, shared.get(target, frozenset())):
            arrays = _artifact(run.run_id, SC_SMAPE, tmp, {run.run_id: run.artifact_uri})
            if arrays is not None and f"{target}/sc" in arrays:
                pairs.setdefault(target, []).append(
                    (group, arrays[f"{target}/sc"], arrays[f"{target}/smape"])
                )
                picked.setdefault(target, {})[group] = run.seed
                res.run_ids.append(run.run_id)
                break
        else:
            if runs:
                res.notes.append(f"{group}, {target}: no run with {SC_SMAPE}.")
    for target, seeds in picked.items():
        if len(set(seeds.values())) > 1:
            res.notes.append(f"{target}: the panels are of different seeds ("
                             + ", ".join(f"{g} seed {s}" for g, s in seeds.items()) + ").")
    if not pairs:  # none of its runs yet (the usual case after the demo), or runs without the pairs
        res.missing = f"{'no runs with SC-SMAPE pairs' if any(used.values()) else 'no runs yet'}; {hint}."
        return res
    groups = list(dict.fromkeys(g for g, _ in used))
    ran = [g for g in groups if any(g == p[0] for ps in pairs.values() for p in ps)]
    if ran != groups:  # say which side ran: "MSE vs TV" only when both did
        res.title = f"{title.split(':')[0]}: {', '.join(ran)} only ({subject})" if subject else res.title
        res.notes.append(f"not drawn: {', '.join(g for g in groups if g not in ran)} (no runs); {hint}.")
    ordered = {t: pairs[t] for t in TARGETS if t in pairs}
    res.files = _save(draw_sc_smape(ordered), out_dir, key)
    return res


def prediction(
    table2: Table, out_dir: Path, tmp: Path, model: str = DIAG, roots: dict[str, str] | None = None
) -> FigureResult:
    """Predicted vs true signals over the first test experiment (the paper's Figure 5): per target, the
    run of `model`'s Table 2 window and seed with the lowest validation criterion. roots: run id -> the
    run's artifact root, where known."""
    res = FigureResult("fig_prediction", f"Predicted vs true signals, {label(model)}", "")
    best = table2.extra.get("best", {}).get(model)
    if not best:
        res.missing = f"no complete {label(model)} cell in Table 2; run the `encdec` sweep."
        return res
    seed = min(best["seeds"], key=lambda s: s["criterion"])
    res.caption = (
        f"{label(model)} at W = {best['window']} (seed {seed['seed']}, the lowest validation "
        f"SMAPE of Table 2's window), first test experiment, from {PREDICTION}."
    )
    panels = []
    for target in TARGETS:
        run_id = seed["by_target"][target]
        arrays = _artifact(run_id, PREDICTION, tmp, roots or {})
        names = [str(n) for n in arrays["targets"]] if arrays is not None else []
        if target not in names:
            res.notes.append(f"{target}: run {run_id} has no {PREDICTION} for it.")
            continue
        j = names.index(target)
        panels.append((target, arrays["steps"], arrays["true"][:, j], arrays["pred"][:, j]))
        res.run_ids.append(run_id)
    if not panels:
        res.missing = f"the selected runs have no {PREDICTION}."
        return res
    fig = Figure(figsize=(9, 2.4 * len(panels)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (target, steps, true, pred) in zip(axes, panels, strict=True):
        seconds = np.asarray(steps) / SAMPLE_RATE_HZ
        ax.plot(seconds, true, lw=1.0, label="true")
        ax.plot(seconds, pred, lw=1.0, ls="--", label="predicted")
        ax.set_ylabel(f"{target} [{UNITS[target].replace('*', '·')}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{label(model)}, W = {best['window']}: first test experiment", fontsize=10)
    axes[-1].set_xlabel("time in the experiment [s]")
    res.files = _save(fig, out_dir, res.key)
    return res


# One (colour, marker) pair per model, fixed by the registry's order: 14 distinct pairs, and a model keeps
# its look across reports. Colours: matplotlib's tab20 without its light shades taken twice; markers differ
# within each family so a one-point model is still told apart.
_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31", "#843c39"]
_MARKERS = ["o", "s", "^", "v", "D", "P", "X", "*", "<", ">", "h", "p", "d", "8"]
STYLES: dict[str, tuple[str, str]] = {k: (_COLOURS[i], _MARKERS[i]) for i, k in enumerate(MODELS)}


def metric_vs_window(table2: Table, out_dir: Path) -> FigureResult:
    """Each model's test SMAPE and R² (mean over targets and seeds) against the window: one line per model
    (its own colour and marker, legend beside the axes), or, when every model ran at one window only (a
    demo sweep), a bar per model."""
    res = FigureResult(
        "fig_metric_window",
        "Test metrics against window size",
        "Test SMAPE and R², averaged over i_d, i_q, torque and seeds, for every window a model "
        "ran at (the Table 2 runs).",
    )
    curves = table2.extra.get("curves", {})
    if not curves:
        res.missing = "no complete Table 2 cell; run the `benchmarks` sweep."
        return res
    keys = [k for k in MODELS if k in curves]
    for key in keys:
        res.run_ids += [rid for w in sorted(curves[key]) for rid in curves[key][w]["runs"]]
    ticks = sorted({w for c in curves.values() for w in c})
    names = ("test SMAPE [%]", "test R²")
    if len(ticks) == 1:
        res.title = f"Test metrics per model at W = {ticks[0]}"
        res.caption = (f"Test SMAPE and R², averaged over i_d, i_q, torque and seeds; every model ran at "
                       f"W = {ticks[0]} only, so one bar per model.")
        fig = Figure(figsize=(11, 4.6), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, 2)
        w = ticks[0]
        for ax, metric, name in zip(axes, ("smape", "r2"), names, strict=True):
            values = [curves[k][w][metric] for k in keys]
            ax.bar(range(len(keys)), values, color=[STYLES[k][0] for k in keys])
            ax.set_xticks(range(len(keys)), [label(k) for k in keys], rotation=60, ha="right", fontsize=8)
            ax.set_ylabel(name)
            ax.grid(alpha=0.3, axis="y")
        res.files = _save(fig, out_dir, res.key)
        return res
    fig = Figure(figsize=(12.5, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for key in keys:
        windows = sorted(curves[key])
        colour, marker = STYLES[key]
        style = "-" if MODELS[key].family != "encdec" else ":"
        for ax, metric in zip(axes, ("smape", "r2"), strict=True):
            ax.plot(windows, [curves[key][w][metric] for w in windows], style, color=colour, marker=marker,
                    ms=5, label=label(key))
    for ax, name in zip(axes, names, strict=True):
        ax.set_xscale("log")
        ax.set_xticks(ticks, [str(w) for w in ticks])  # the windows that ran, not powers of ten
        ax.minorticks_off()
        ax.set_xlabel("window W [samples]")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3, which="both")
    # outside the axes: inside, it covered the best (lowest-SMAPE, highest-R²) points
    fig.legend(*axes[1].get_legend_handles_labels(), loc="outside right center", fontsize=8, frameon=False)
    res.files = _save(fig, out_dir, res.key)
    return res


def all_figures(
    tables: dict[str, Table], out_dir: Path, artifact_uris: dict[str, str] | None = None
) -> list[FigureResult]:
    """The four figures from the built tables (artifacts fetched into a temporary folder). artifact_uris:
    run id -> the run's artifact root (RunRecord.artifact_uri), where known."""
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        return [
            sc_smape(
                "fig_sc_smape_loss",
                "SC-SMAPE: MSE vs TV-weighted MSE (DiagBiRNN-Skip)",
                tables["table3"].extra["runs"],
                out_dir,
                tmp,
                "run the `loss` sweep",
                "DiagBiRNN-Skip",
            ),
            sc_smape(
                "fig_sc_smape_finetune",
                "SC-SMAPE: simulated vs fine-tuned (sensor test split)",
                tables["table4"].extra["runs"],
                out_dir,
                tmp,
                FINETUNE_HINT,
                "sensor test split",
            ),
            prediction(tables["table2"], out_dir, tmp, roots=artifact_uris),
            metric_vs_window(tables["table2"], out_dir),
        ]

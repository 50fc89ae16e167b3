"""The report as a reader meets it: figures that tell 14 models apart, titles that say what ran, an index
page with Figure 1, left-aligned text and each sweep parent's status."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from conftest import sqlite_store
from motorsweep.models import MODELS
from motorsweep.report import build_report, load_runs
from motorsweep.report import figures as figs
from motorsweep.report.tables import Table
from motorsweep.signals import TARGETS
from test_report import Store, _npz


def curves(windows_of) -> dict:
    rng = np.random.default_rng(0)
    return {k: {w: {"smape": float(rng.uniform(5, 15)), "r2": float(rng.uniform(0.5, 0.9)), "runs": [k]}
                for w in windows_of(i)} for i, k in enumerate(MODELS)}


def test_fourteen_models_have_fourteen_distinct_colour_marker_pairs():
    assert set(figs.STYLES) == set(MODELS)
    assert len(set(figs.STYLES.values())) == 14
    assert len({c for c, _ in figs.STYLES.values()}) == 14 and len({m for _, m in figs.STYLES.values()}) == 14


def test_metric_figure_lines_for_several_windows_bars_for_one(tmp_path):
    t = Table("table2", "", "", ["x"])
    t.extra = {"curves": curves(lambda i: [100] if i % 5 == 0 else [5, 20, 100])}
    lines = figs.metric_vs_window(t, tmp_path / "lines")
    assert lines.title == "Test metrics against window size" and lines.files[0].stat().st_size > 0
    t.extra = {"curves": curves(lambda i: [100])}
    bars = figs.metric_vs_window(t, tmp_path / "bars")
    assert bars.title == "Test metrics per model at W = 100" and "one bar per model" in bars.caption
    assert len(bars.run_ids) == 14


def sc_run(store: Store, tmp: Path, loss: str, target: str, sweep: str) -> str:
    sc = np.linspace(0, 10, 50)
    pairs = {f"{target}/sc": sc, f"{target}/smape": sc / 2}
    art = _npz(tmp / f"{loss}{target}", "sc_smape_test.npz", **pairs)
    return store.run("encdec_diag_birnn_skip", 100, target, 0, loss=loss, sweep=sweep,
                     artifacts=[("eval", art)])


def test_sc_smape_title_names_the_side_that_ran_and_index_reads_well(tmp_path):
    store = Store(sqlite_store(tmp_path / "mlflow.db"))
    for t in TARGETS:
        sc_run(store, tmp_path, "tv_mse", t, "encdec")
    out = tmp_path / "reports"
    # Figure 1 as `python -m motorsweep.data plot` leaves it for the runs' dataset (cpu)
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "cpu-0123456789ab_exp0020.png").write_bytes(b"\x89PNG\r\n")
    report = build_report(load_runs(store.uri, sweeps=["encdec"]), out)
    loss_fig = next(f for f in report.figures if f.key == "fig_sc_smape_loss")
    assert loss_fig.title == "SC-SMAPE: TV-weighted MSE loss only (DiagBiRNN-Skip)"
    assert any("MSE loss (no runs)" in n for n in loss_fig.notes)

    for t in TARGETS:
        sc_run(store, tmp_path / "mse", "mse", t, "loss")
    both = build_report(load_runs(store.uri), tmp_path / "both")
    assert next(f for f in both.figures if f.key == "fig_sc_smape_loss").title == (
        "SC-SMAPE: MSE vs TV-weighted MSE (DiagBiRNN-Skip)")

    page = (out / "index.html").read_text()
    assert "src='figures/cpu-0123456789ab_exp0020.png'" in page  # Figure 1
    assert "](figures/cpu-0123456789ab_exp0020.png)" in (out / "index.md").read_text()
    assert "td,th{" in page and "text-align:left" in page.split("td.n")[0] and "td.n{text-align:right" in page
    # text cells plain (left), numbers class n (right)
    assert "<td>DiagBiRNN-Skip</td>" in page and re.search(r"<td class='n'>[\d.]+</td>", page)
    # the parent of a --sweep selection is read for its status, and the sweep is named
    assert f"<td>encdec</td><td>{store.parents['encdec']}</td><td>FINISHED</td>" in page


def test_an_sc_smape_figure_says_whether_it_had_no_runs_or_runs_without_the_pairs(tmp_path):
    store = Store(sqlite_store(tmp_path / "mlflow.db"))
    for t in TARGETS:  # runs of the loss figure's model and window, logged without their SC-SMAPE pairs
        store.run("encdec_diag_birnn_skip", 100, t, 0, sweep="encdec")
    report = build_report(load_runs(store.uri), tmp_path / "rep")
    missing = {f.key: f.missing for f in report.figures}
    assert missing["fig_sc_smape_loss"].startswith("no runs with SC-SMAPE pairs; ")
    assert missing["fig_sc_smape_finetune"].startswith("no runs yet; run the `finetune` sweep")


def test_an_sc_smape_column_compares_one_seed_the_groups_share(tmp_path):
    """TV-weighted MSE ran seeds 0 and 1, MSE seeds 1 and 2: both rows draw seed 1, not each its lowest."""
    store = Store(sqlite_store(tmp_path / "mlflow.db"))
    ids = {}
    for loss, seeds in (("tv_mse", (0, 1)), ("mse", (1, 2))):
        for seed in seeds:
            sc = np.linspace(0, 10, 50)
            art = _npz(tmp_path / f"{loss}{seed}", "sc_smape_test.npz", **{"i_d/sc": sc, "i_d/smape": sc})
            ids[loss, seed] = store.run("encdec_diag_birnn_skip", 100, "i_d", seed, loss=loss, sweep="loss",
                                        artifacts=[("eval", art)])
    fig = next(f for f in build_report(load_runs(store.uri), tmp_path / "rep").figures
               if f.key == "fig_sc_smape_loss")
    assert sorted(fig.run_ids) == sorted([ids["tv_mse", 1], ids["mse", 1]])
    assert not any("different seeds" in n for n in fig.notes)

    # no seed in common: each row its lowest, and the note says the seeds differ
    store2 = Store(sqlite_store(tmp_path / "two.db"))
    for loss, seed in (("tv_mse", 0), ("mse", 2)):
        sc = np.linspace(0, 10, 50)
        art = _npz(tmp_path / "b" / f"{loss}{seed}", "sc_smape_test.npz", **{"i_d/sc": sc, "i_d/smape": sc})
        store2.run("encdec_diag_birnn_skip", 100, "i_d", seed, loss=loss, sweep="loss",
                   artifacts=[("eval", art)])
    fig = next(f for f in build_report(load_runs(store2.uri), tmp_path / "rep2").figures
               if f.key == "fig_sc_smape_loss")
    assert any(n.startswith("i_d: the panels are of different seeds (") and "seed 0" in n and "seed 2" in n
               for n in fig.notes), fig.notes

"""The report rebuilds the paper's tables from MLflow runs, and its numbers are the runs' numbers.

A real SQLite store is filled through MlflowClient with known metric values (several models, windows,
targets and seeds; a failed, a running, a duplicate and an incomplete configuration; missing models), the
report is built, and every cell is checked against values computed here from the known numbers. One
end-to-end test runs a real tiny sweep and the report CLI in subprocesses.
"""

from __future__ import annotations

import csv
import functools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

from conftest import REPO, run_cli, sqlite_store
from motorsweep import tracking
from motorsweep.models import MODELS, build_model, default_config, label, summarize
from motorsweep.report import build_report, load_runs, sig, table2
from motorsweep.report.__main__ import main as report_main

TARGETS = ("i_d", "i_q", "torque")
T0 = 1_700_000_000_000  # ms; every run gets an explicit start time so "newest" is well defined


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Model builds here are one-window forwards: extra threads only contend on a shared machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ---- a store with known runs ------------------------------------------------------------------------------


def known(model: str, window: int, target: str, seed: int, loss: str = "tv_mse") -> dict[str, float]:
    """Deterministic, distinct metric values of one run. Validation prefers W=20 for ffnn_shallow while the
    test split prefers W=50, so a test can tell which split the window was chosen on."""
    k = sum(map(ord, model)) % 7 + TARGETS.index(target) + 1.0
    val_smape = {10: 30.0, 20: 10.0, 50: 20.0}.get(window, 5.0) + k + 0.37 * seed + (loss == "mse")
    if (model, window, target) == ("ffnn_shallow", 50, "i_d"):
        val_smape = 1.0  # one target prefers W=50, the average over targets still prefers W=20
    test = {
        "mae": 3.0 + k + 0.11 * seed + window / 1000,
        "smape": 40.0 - window / 10 + k + 0.7 * seed,
        "r2": 0.5 + window / 1000 - 0.013 * seed * k + 0.01 * (loss == "tv_mse"),
    }
    m = {f"val/{target}/smape": val_smape, f"val/{target}/mae": 1.0 + k}
    m.update({f"test/{target}/{name}": v for name, v in test.items()})
    m["n_params"] = float(n_params(model, window))
    return m


@functools.cache
def n_params(model: str, window: int) -> int:
    return summarize(build_model(default_config(model), window))["params"]


class Store:
    """Log runs through the real MLflow client; remembers what it logged."""

    def __init__(self, uri: str):
        self.uri = tracking.configure(uri)
        self.client = MlflowClient(self.uri)
        self.exp = tracking.ensure_experiment("motorsweep")
        self.clock = T0
        self.parents: dict[str, str] = {}

    def parent(self, sweep: str) -> str:
        if sweep not in self.parents:
            run = self.client.create_run(
                self.exp,
                start_time=self.tick(),
                run_name=sweep,
                tags={"motorsweep.kind": "parent", "motorsweep.sweep": sweep},
            )
            self.client.set_terminated(run.info.run_id, "FINISHED")
            self.parents[sweep] = run.info.run_id
        return self.parents[sweep]

    def tick(self) -> int:
        self.clock += 1000
        return self.clock

    def run(
        self,
        model: str,
        window: int,
        target: str,
        seed: int,
        loss: str = "tv_mse",
        dataset: str = "cpu",
        sweep: str = "benchmarks",
        status: str = "FINISHED",
        metrics: dict | None = None,
        mode: str = "train",
        init_from: str = "",
        failure: str = "",
        artifacts: list[tuple[str, Path]] = (),
        tags: dict[str, str] | None = None,
    ) -> str:
        extra_tags = tags
        tags = {
            "motorsweep.model": model,
            "motorsweep.family": MODELS[model].family,
            "motorsweep.window": str(window),
            "motorsweep.loss": loss,
            "motorsweep.dataset": dataset,
            "motorsweep.target": target,
            "motorsweep.seed": str(seed),
            "motorsweep.mode": mode,
            "motorsweep.sweep": sweep,
            "motorsweep.config_hash": f"{model}{window}{target}{seed}{loss}{dataset}{mode}",
            "mlflow.parentRunId": self.parent(sweep),
        }
        if init_from:
            tags["motorsweep.init_from"] = init_from
        if failure:
            tags["motorsweep.failure"] = failure
        tags.update(extra_tags or {})
        run = self.client.create_run(
            self.exp, start_time=self.tick(), tags=tags, run_name=f"{model}-w{window}-{target}-s{seed}"
        )
        rid = run.info.run_id
        if metrics is None:
            metrics = {}
            for t in TARGETS if target == "all" else (target,):
                metrics.update(known(model, window, t, seed, loss))
        self.client.log_batch(rid, metrics=[Metric(k, float(v), self.clock, 0) for k, v in metrics.items()])
        for dest, path in artifacts:
            self.client.log_artifact(rid, str(path), dest)
        if status != "RUNNING":
            self.client.set_terminated(rid, status)
        return rid


def _npz(tmp: Path, name: str, **arrays) -> Path:
    path = tmp / name
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


@pytest.fixture(scope="module")
def filled(tmp_path_factory) -> Store:
    """The scenario the fidelity tests read (see the module docstring); built once, read-only."""
    tmp_path = tmp_path_factory.mktemp("report_store")
    s = Store(sqlite_store(tmp_path / "mlflow.db"))
    art = tmp_path / "art"
    # An older duplicate of one configuration, with other numbers: the newer run must win.
    s.run(
        "ffnn_shallow",
        20,
        "i_d",
        0,
        metrics={
            "val/i_d/smape": 0.0,
            "test/i_d/mae": 999.0,
            "test/i_d/smape": 99.0,
            "test/i_d/r2": -9.0,
            "n_params": 1.0,
        },
    )
    for window in (10, 20, 50):
        for seed in (0, 1):
            for t in TARGETS:
                s.run("ffnn_shallow", window, t, seed)
    s.run("ffnn_shallow", 20, "i_d", 0, dataset="tiny", sweep="demo")  # another dataset: left out
    for t in ("i_d", "i_q"):  # incomplete: no torque run
        s.run("lstm_shallow", 100, t, 0)
    s.run("rnn_shallow", 50, "all", 0)  # only a multi-output run
    s.run("cnn_deep", 100, "i_d", 0, status="FAILED", failure="non-finite loss: nan at step 3", metrics={})
    s.run("cnn_deep", 100, "i_q", 0, status="FAILED", failure="non-finite loss: nan at step 7", metrics={})
    s.run("ffnn_deep", 20, "i_d", 0, status="RUNNING", metrics={})
    for loss in ("mse", "tv_mse"):
        for seed in (0, 1, 2):
            for t in TARGETS:
                sc = np.linspace(0, 10 + seed, 50)
                arts = [
                    (
                        "eval",
                        _npz(
                            art / f"{loss}{seed}{t}",
                            "sc_smape_test.npz",
                            **{f"{t}/sc": sc, f"{t}/smape": sc / 2},
                        ),
                    ),
                    (
                        "eval",
                        _npz(
                            art / f"{loss}{seed}{t}",
                            "prediction_test.npz",
                            steps=np.arange(100),
                            true=np.sin(np.arange(100.0))[:, None],
                            pred=np.cos(np.arange(100.0))[:, None],
                            targets=np.array([t]),
                        ),
                    ),
                ]
                s.run(
                    "encdec_diag_birnn_skip",
                    100,
                    t,
                    seed,
                    loss=loss,
                    sweep="encdec" if loss == "tv_mse" else "loss",
                    artifacts=arts,
                )
    return s


@pytest.fixture(scope="module")
def built(filled, tmp_path_factory):
    """The report over `filled`, built once: (Report, its folder)."""
    out = tmp_path_factory.mktemp("report_out")
    return build_report(load_runs(filled.uri), out), out


def rows_of(path: Path) -> dict[str, dict[str, str]]:
    with open(path, newline="") as f:
        return {r[next(iter(r))].split(" [")[0].rstrip(" †"): r for r in csv.DictReader(f)}


def md_rows(path: Path) -> dict[str, list[str]]:
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("| ") and not line.startswith("| Model") and not line.startswith("| Quantity"):
            cells = [c.strip() for c in line.strip("|").split(" | ")]
            out[cells[0].split(" [")[0].rstrip(" †")] = cells
    return out


def stat(values: list[float]) -> tuple[float, float | None]:
    return float(np.mean(values)), (float(np.std(values, ddof=1)) if len(values) > 1 else None)


def shown(mean: float, std: float | None) -> str:
    return sig(mean) if std is None else f"{sig(mean)} ± {sig(std, 2)}"


# ---- tests ------------------------------------------------------------------------------------------------


def test_table2_every_cell_matches_the_runs(built):
    report, out = built
    csv_rows, md = rows_of(out / "table2.csv"), md_rows(out / "table2.md")
    assert list(csv_rows) == [label(k) for k in MODELS]  # the 14 rows in the paper's order

    # Shallow FFNN: W=20 wins on validation (W=50 would win on test), two seeds, averages over targets.
    row, cells = csv_rows["Shallow Feed-Forward"], md["Shallow Feed-Forward"]
    assert row["Window"] == "20" and row["Seeds"] == "2"
    assert row["Parameters"] == str(int(known("ffnn_shallow", 20, "i_d", 0)["n_params"]))
    for metric, col in (("mae", "MAE"), ("smape", "SMAPE (%)"), ("r2", "R²")):
        per_seed = [
            np.mean([known("ffnn_shallow", 20, t, s)[f"test/{t}/{metric}"] for t in TARGETS]) for s in (0, 1)
        ]
        mean, std = stat(per_seed)
        assert float(row[col]) == pytest.approx(mean, rel=1e-12)
        assert float(row[f"{col} std"]) == pytest.approx(std, rel=1e-12)
        assert shown(mean, std) in cells
    assert cells[1:4] == ["20", row["Parameters"], "2"]

    # DiagBiRNN-Skip: only the tv_mse runs (the paper's loss), three seeds.
    row = csv_rows["DiagBiRNN-Skip"]
    per_seed = [
        np.mean([known("encdec_diag_birnn_skip", 100, t, s)[f"test/{t}/r2"] for t in TARGETS])
        for s in (0, 1, 2)
    ]
    assert (row["Window"], row["Seeds"]) == ("100", "3")
    assert float(row["R²"]) == pytest.approx(np.mean(per_seed), rel=1e-12)

    # A multi-output-only model is shown, marked, from its one run.
    row = csv_rows["Shallow RNN"]
    assert row["Window"] == "50" and "multi-output" in row["notes"]
    assert "Shallow RNN †" in (out / "table2.md").read_text()
    assert float(row["MAE"]) == pytest.approx(
        np.mean([known("rnn_shallow", 50, t, 0)[f"test/{t}/mae"] for t in TARGETS]), rel=1e-12
    )

    # Missing and incomplete models are dashes with a note naming the sweep.
    assert md["Shallow LSTM"][1:] == ["—"] * 6 and "only i_d, i_q" in csv_rows["Shallow LSTM"]["notes"]
    assert "`benchmarks` sweep" in csv_rows["Shallow LSTM"]["notes"]
    assert (
        md["Skip"][1:] == ["—"] * 6
        and csv_rows["Skip"]["notes"] == "No finished run; run the `encdec` sweep."
    )
    assert csv_rows["Deep CNN"]["notes"] == "No finished run; run the `benchmarks` sweep."
    text = (out / "table2.md").read_text()
    assert "2 failed runs left out (1× non-finite loss: nan at step " in text
    assert "1× non-finite loss: nan at step 3" in text and "1× non-finite loss: nan at step 7" in text
    assert "1 run still RUNNING skipped" in text
    assert "1 older finished run(s)" in text  # the duplicate
    assert "other datasets left out: tiny (1 finished)" in text
    assert "another loss left out: mse (9)" in text
    assert "lowest validation SMAPE averaged over i_d, i_q and torque" in text  # the criterion, stated
    assert report.tables["table2"].extra["best"]["ffnn_shallow"]["window"] == 20


def test_table3_per_target_and_loss(built):
    _, out = built
    rows = rows_of(out / "table3.csv")
    assert list(rows) == ["i_d (A)", "i_q (A)", "torque (N·m)"]
    for t, name in zip(TARGETS, rows, strict=True):
        for loss, group in (("mse", "MSE loss"), ("tv_mse", "TV-weighted MSE loss")):
            assert rows[name][f"{group} Seeds"] == "3"
            for metric, col in (("mae", "MAE"), ("smape", "SMAPE (%)"), ("r2", "R²")):
                mean, std = stat(
                    [
                        known("encdec_diag_birnn_skip", 100, t, s, loss)[f"test/{t}/{metric}"]
                        for s in (0, 1, 2)
                    ]
                )
                assert float(rows[name][f"{group} {col}"]) == pytest.approx(mean, rel=1e-12)
                assert float(rows[name][f"{group} {col} std"]) == pytest.approx(std, rel=1e-12)
    md = md_rows(out / "table3.md")["i_q (A)"]
    mean, std = stat(
        [known("encdec_diag_birnn_skip", 100, "i_q", s, "mse")["test/i_q/smape"] for s in (0, 1, 2)]
    )
    assert md[3] == shown(mean, std)


def test_table4_dashes_then_sensor_runs(tmp_path):
    filled = Store(sqlite_store(tmp_path / "mlflow.db"))
    filled.run("encdec_diag_birnn_skip", 100, "i_d", 0, sweep="encdec")  # simulation only
    out = tmp_path / "rep"
    build_report(load_runs(filled.uri), out)
    text = (out / "table4.md").read_text()
    assert "run the `finetune` sweep (needs the sensor-domain dataset, dataset=sensor)" in text
    assert all(cells[1:] == ["—"] * 8 for cells in md_rows(out / "table4.md").values())

    source = "0" * 32  # the simulation run the weights came from
    for seed in (0, 1):
        for t in TARGETS:
            filled.run(
                "encdec_diag_birnn_skip",
                100,
                t,
                seed,
                dataset="sensor",
                sweep="finetune",
                mode="evaluate",
                init_from=source,
                metrics={
                    f"test/{t}/mae": 10.0 + seed,
                    f"test/{t}/smape": 5.0 + seed,
                    f"test/{t}/r2": 0.5 - seed / 10,
                },
            )
            filled.run(
                "encdec_diag_birnn_skip",
                100,
                t,
                seed,
                dataset="sensor",
                sweep="finetune",
                mode="train",
                init_from=source,
                metrics={
                    f"test/{t}/mae": 8.0 + seed,
                    f"test/{t}/smape": 3.0 + seed,
                    f"test/{t}/r2": 0.7 - seed / 10,
                },
            )
    build_report(load_runs(filled.uri), out)
    rows = rows_of(out / "table4.csv")
    for name in rows:
        assert rows[name]["Simulated model Seeds"] == rows[name]["Fine-tuned model Seeds"] == "2"
        assert float(rows[name]["Simulated model MAE"]) == 10.5
        assert float(rows[name]["Fine-tuned model SMAPE (%)"]) == 3.5
        assert float(rows[name]["Fine-tuned model R²"]) == pytest.approx(0.65, rel=1e-12)
    assert "needs the sensor-domain dataset" not in (out / "table4.md").read_text()  # no "missing" note now
    # The sensor runs feed neither Table 2 nor Table 3.
    assert rows_of(out / "table3.csv")["i_d (A)"]["TV-weighted MSE loss Seeds"] == "1"
    assert rows_of(out / "table2.csv")["DiagBiRNN-Skip"]["Window"] == ""


def test_all_formats_figures_and_index(filled, built):
    report, out = built
    for key in ("table1", "table2", "table3", "table4"):
        for ext in ("md", "tex", "csv"):
            assert (out / f"{key}.{ext}").stat().st_size > 0
        tex = (out / f"{key}.tex").read_text()
        assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex and "\\label{tab:" in tex
        assert "\\\\ [" not in tex  # LaTeX would read "[n]" after a line break as a length
    assert r"\cmidrule(lr){2-5}" in (out / "table3.tex").read_text()
    drawn = {f.key for f in report.figures if not f.missing}
    assert drawn == {"fig_sc_smape_loss", "fig_prediction", "fig_metric_window"}
    for key in drawn:
        assert (out / f"{key}.png").read_bytes()[:4] == b"\x89PNG" and (out / f"{key}.pdf").read_bytes()[
            :4
        ] == b"%PDF"
    missing = next(f for f in report.figures if f.key == "fig_sc_smape_finetune")
    assert "finetune" in missing.missing

    index = (out / "index.md").read_text()
    for table in report.tables.values():
        assert table.title in index and f"({table.key}.tex)" in index and f"({table.key}.csv)" in index
    for key in drawn:
        assert f"]({key}.png)" in index and f"({key}.pdf)" in index
    assert "Not drawn: no runs yet; run the `finetune` sweep" in index
    for sweep, parent in filled.parents.items():
        assert f"| {sweep} | `{parent}` |" in index
    assert "| benchmarks | `{}` | FINISHED | 25 | 22 | 2 | 1 |".format(filled.parents["benchmarks"]) in index
    assert "from 3 runs: sweep encdec" in index  # the prediction figure's source
    page = (out / "index.html").read_text()
    assert all(f"<h3 id='{k}'>" in page for k in report.tables) and all(
        f"src='{k}.png'" in page for k in drawn
    )


# Parameter counts at W = 100 with one output channel, as published (the FFNNs from their W formula,
# 3072·W + 657,409 and 3072·W + 690,177): the Table 1 column must match these, not the code that makes it.
TABLE1_PARAMS = {
    "Shallow Feed-Forward": 964_609,
    "Deep Feed-Forward": 997_377,
    "Shallow RNN": 9_889,
    "Deep RNN": 12_001,
    "Shallow LSTM": 13_441,
    "Deep LSTM": 21_889,
    "Shallow CNN": 518_721,
    "Deep CNN": 650_049,
    "Shallow EncDec": 309_185,
    "Deep EncDec": 1_096_385,
    "Skip": 364_801,
    "RNN-Skip": 638_145,
    "BiRNN-Skip": 967_105,
    "DiagBiRNN-Skip": 618_465,
}


def test_table1_counts_are_the_published_ones(tmp_path):
    build_report(load_runs(f"sqlite:///{tmp_path / 'none.db'}"), tmp_path / "rep")
    assert not (tmp_path / "none.db").exists()  # a report never creates a store
    rows = rows_of(tmp_path / "rep" / "table1.csv")
    assert {name: int(row["Parameters"]) for name, row in rows.items()} == TABLE1_PARAMS
    assert rows["Shallow CNN"]["Family"] == "cnn" and rows["Skip"]["Family"] == "encdec"
    assert rows["DiagBiRNN-Skip"]["Architecture"] == "4 Conv → 4 DiagBiRNN → 4 ConvTranspose"
    assert rows["Shallow Feed-Forward"]["Input"] == "Flattened vector"
    assert "No runs read: no MLflow store" in (tmp_path / "rep" / "index.md").read_text()


def test_selection_by_sweep_and_parent(filled, tmp_path):
    only = load_runs(filled.uri, sweeps=["loss"])
    assert {r.sweep for r in only.records} == {"loss"} and len(only.records) == 9
    both = load_runs(filled.uri, sweeps=["encdec", "loss"])
    assert len(both.records) == 18 and {p["sweep"] for p in both.parents} == {"encdec", "loss"}
    child = load_runs(filled.uri, parent=filled.parents["encdec"])
    assert len(child.records) == 9 and [p["run_id"] for p in child.parents] == [filled.parents["encdec"]]
    t2 = table2(load_runs(filled.uri, filter_string="tags.`motorsweep.model` = 'ffnn_shallow'").records)
    assert t2.extra["best"].keys() == {"ffnn_shallow"}


def test_cli_prints_what_it_wrote(filled, tmp_path, capsys):
    out = tmp_path / "rep"
    assert report_main(["--tracking-uri", filled.uri, "--sweep", "benchmarks", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out / 'table2.tex'}" in printed and f"wrote {out / 'index.md'}" in printed
    assert "read 25 runs" in printed
    assert "sweep benchmarks" in (out / "index.md").read_text()


def _e2e(home: Path, tmp_path: Path, models: str) -> None:
    store = sqlite_store(tmp_path / "mlflow.db")
    run_cli(
        [
            "-m",
            f"model={models}",
            "window=30,40",
            "target=i_d,i_q,torque",
            "dataset=tiny",
            "trainer=smoke",
            "eval.max_experiments=1",
            "eval.step=1",
            f"mlflow.tracking_uri={store}",
        ],
        home,
        timeout=900,
    )
    out = tmp_path / "rep"
    proc = subprocess.run(
        [sys.executable, "-m", "motorsweep.report", "--tracking-uri", store, "--out", str(out)],
        cwd=REPO,
        env=dict(os.environ, MOTORSWEEP_HOME=str(home)),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "wrote" in proc.stdout and (out / "index.md").exists()

    tracking.configure(store)
    runs = [r for r in tracking.runs_frame("motorsweep") if r["status"] == "FINISHED"]
    rows = rows_of(out / "table2.csv")
    for key in models.split(","):
        mine = [r for r in runs if r["tags"]["motorsweep.model"] == key]
        assert len(mine) == 6

        def mean(split: str, metric: str, window: int, mine=mine) -> float:
            values = [
                r["metrics"][f"{split}/{r['tags']['motorsweep.target']}/{metric}"]
                for r in mine
                if r["tags"]["motorsweep.window"] == str(window)
            ]
            return float(np.mean(values))

        best = min((30, 40), key=lambda w: (mean("val", "smape", w), w))
        row = rows[label(key)]
        assert row["Window"] == str(best) and row["Seeds"] == "1"
        assert row["Parameters"] == str(
            int(next(r for r in mine if r["tags"]["motorsweep.window"] == str(best))["metrics"]["n_params"])
        )
        for metric, col in (("mae", "MAE"), ("smape", "SMAPE (%)"), ("r2", "R²")):
            assert float(row[col]) == pytest.approx(mean("test", metric, best), rel=1e-12)


def test_end_to_end_tiny_sweep(home, tmp_path):
    _e2e(home, tmp_path, "ffnn_shallow")


@pytest.mark.slow
def test_end_to_end_tiny_sweep_two_models(home, tmp_path):
    _e2e(home, tmp_path, "ffnn_shallow,encdec_diag_birnn_skip")
    assert (tmp_path / "rep" / "fig_prediction.png").exists()

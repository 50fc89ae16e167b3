"""The claims report: paired intervals and verdicts by hand, then the claims sweep end to end at the smoke
scale with every cell checked against the runs' logged metrics (read with MlflowClient, not the report)."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from conftest import run_cli
from motorsweep.report import claims as C
from motorsweep.report.collect import RunRecord

# Student t 0.975 quantiles, from printed tables (independent of scipy)
T975 = {1: 12.706204736174707, 2: 4.302652729911275, 4: 2.7764451051977987}


@pytest.mark.parametrize("df", sorted(T975))
def test_t_quantile_matches_printed_tables(df):
    assert C.t_quantile(0.975, df) == pytest.approx(T975[df], rel=1e-9)


def test_paired_interval_by_hand():
    a, b = [1.0, 2.0, 3.0], [0.5, 1.0, 2.5]
    d = [0.5, 1.0, 0.5]  # mean 2/3, sd sqrt(1/12)
    p = C.Paired.of(a, b)
    half = T975[2] * math.sqrt(1 / 12) / math.sqrt(3)
    assert p.n == 3
    assert p.diff == pytest.approx(sum(d) / 3)
    assert (p.ci_low, p.ci_high) == (pytest.approx(2 / 3 - half), pytest.approx(2 / 3 + half))
    one = C.Paired.of([1.0], [0.0])
    assert one.n == 1 and math.isnan(one.ci_low)


@pytest.mark.parametrize(
    "metric,low,high,expected",
    [
        ("smape", -2.0, -1.0, "holds"),  # A lower: better
        ("smape", 1.0, 2.0, "contradicted"),
        ("smape", -1.0, 1.0, "inconclusive"),
        ("r2", 0.01, 0.02, "holds"),  # A higher: better
        ("r2", -0.02, -0.01, "contradicted"),
    ],
)
def test_verdict_follows_the_interval_and_the_metric_direction(metric, low, high, expected):
    p = C.Paired(3, (low + high) / 2, low, high)
    assert C.verdict(p, metric)[0] == expected


def test_a_capped_run_makes_any_verdict_inconclusive():
    p = C.Paired(3, -1.5, -2.0, -1.0)
    v, why = C.verdict(p, "smape", n_capped=2)
    assert v == "inconclusive" and "step cap" in why and "holds otherwise" in why


def test_noninferiority_allows_five_percent_of_b():
    # B's SMAPE 10 %: A may be worse by under 0.5 points
    assert C.verdict(C.Paired(3, 0.2, 0.1, 0.4), "smape", True, 10.0)[0] == "holds"
    assert C.verdict(C.Paired(3, 0.8, 0.6, 1.0), "smape", True, 10.0)[0] == "contradicted"
    assert C.verdict(C.Paired(3, 0.4, 0.1, 0.7), "smape", True, 10.0)[0] == "inconclusive"


ARMS = "encdec_skip,encdec_rnn_skip,encdec_diag_birnn_skip,diag_mse,finetune_evaluate,finetune_train"
TINY = [
    "trainer.epochs=1",
    "trainer.windows_per_epoch=256",
    "trainer.val_windows=128",
    "trainer.batch_size=64",
]


def _independent(client: MlflowClient, exp_id: str, where: str, metric: str) -> dict[int, tuple[float, str]]:
    """seed -> (mean over targets of test/<t>/<metric>, run id), straight from the store."""
    out = {}
    for run in client.search_runs([exp_id], where + " and attributes.status = 'FINISHED'"):
        m = run.data.metrics
        seed = int(run.data.tags["motorsweep.seed"])
        out[seed] = (
            float(np.mean([m[f"test/{t}/{metric}"] for t in ("i_d", "i_q", "torque")])),
            run.info.run_id,
        )
    return out


@pytest.mark.slow  # 75 s on 2 cores (AMD EPYC): every arm at smoke scale, two seeds, the report
def test_claims_sweep_at_smoke_scale_end_to_end(home, store, tmp_path):
    from scipy.stats import ttest_rel

    run_cli(["sweep=claims", "scale=smoke", f"arm={ARMS}", "seed=0,1", f"mlflow.tracking_uri={store}",
             *TINY], home, timeout=900)  # fmt: skip
    out = tmp_path / "reports"
    report = subprocess.run(
        [sys.executable, "-m", "motorsweep.report", "--tracking-uri", store, "--sweep", "claims",
         "--out", str(out)],
        capture_output=True, text=True, env=dict(os.environ, MOTORSWEEP_HOME=str(home)),
    )  # fmt: skip
    assert report.returncode == 0, report.stderr[-3000:]
    rows = list(csv.DictReader(open(out / "claims.csv")))
    assert rows and set(C.CSV_COLUMNS) <= set(rows[0])

    client = MlflowClient(store)
    exp_id = client.get_experiment_by_name("motorsweep").experiment_id
    tag = "tags.`motorsweep.{}` = '{}'".format
    sim = f"{tag('mode', 'train')} and {tag('dataset', 'tiny')}"
    diag = f"{sim} and {tag('model', 'encdec_diag_birnn_skip')}"
    sides = {
        "Skip": f"{sim} and {tag('model', 'encdec_skip')}",
        "RNN-Skip": f"{sim} and {tag('model', 'encdec_rnn_skip')}",
        "DiagBiRNN-Skip, tv_mse": f"{diag} and {tag('loss', 'tv_mse')}",
        "DiagBiRNN-Skip, mse": f"{diag} and {tag('loss', 'mse')}",
        "fine-tuned": f"{tag('mode', 'train')} and {tag('dataset', 'sensor')}",
        "simulation-trained": f"{tag('mode', 'evaluate')} and {tag('dataset', 'sensor')}",
    }
    checks = [("C2a", "RNN-Skip", "Skip"), ("C3", "DiagBiRNN-Skip, tv_mse", "DiagBiRNN-Skip, mse"),
              ("C4", "fine-tuned", "simulation-trained")]  # fmt: skip
    checked = 0
    for claim, a_name, b_name in checks:
        for row in (r for r in rows if r["claim"] == claim):
            a = _independent(client, exp_id, sides[a_name], row["metric"])
            b = _independent(client, exp_id, sides[b_name], row["metric"])
            seeds = sorted(set(a) & set(b))
            assert seeds == [0, 1], (claim, row["metric"], a, b)
            d = [a[s][0] - b[s][0] for s in seeds]
            mean, sd = sum(d) / 2, abs(d[0] - d[1]) / math.sqrt(2)  # two seeds: sd = |d0 - d1| / sqrt 2
            half = T975[1] * sd / math.sqrt(2)
            assert int(row["n_seeds"]) == 2
            assert float(row["mean_a"]) == pytest.approx(np.mean([a[s][0] for s in seeds]), rel=1e-12)
            assert float(row["mean_b"]) == pytest.approx(np.mean([b[s][0] for s in seeds]), rel=1e-12)
            assert float(row["diff"]) == pytest.approx(mean, rel=1e-9, abs=1e-12)
            assert float(row["ci_low"]) == pytest.approx(mean - half, rel=1e-9, abs=1e-12)
            assert float(row["ci_high"]) == pytest.approx(mean + half, rel=1e-9, abs=1e-12)
            assert set(row["run_ids"].split()) == {a[s][1] for s in seeds} | {b[s][1] for s in seeds}
            paired_t = ttest_rel([a[s][0] for s in seeds], [b[s][0] for s in seeds]).pvalue
            assert float(row["p_value"]) == pytest.approx(paired_t, rel=1e-6)
            assert float(row["p_holm"]) >= float(row["p_value"])
            # smoke runs stop at their epoch cap, not at a plateau: nothing can be concluded
            assert row["verdict"] == "inconclusive" and "step cap" in row["why"]
            checked += 1
    assert checked == 2 + 4 + 3  # C2a: smape, mae; C3: smape, mae, r2, top-SC smape; C4: smape, mae, r2
    # models that did not run give rows with no seeds, never a number
    c1_ffnn = [r for r in rows if r["claim"] == "C1" and r["b"].startswith("Shallow Feed-Forward")]
    assert c1_ffnn and all(int(r["n_seeds"]) == 0 and r["verdict"] == "inconclusive" for r in c1_ffnn)
    html = (out / "index.html").read_text()
    assert html.index("The paper's claims") < html.index("Runs read")
    assert "C4" in (out / "claims.md").read_text() and r"\begin{table*}" in (out / "claims.tex").read_text()


def _run(i: int, stopped: str, seed: int, epochs: int = 20, mode: str = "train", **kw) -> RunRecord:
    fields = dict(run_id=f"r{i}", run_name="", status="FINISHED", start_time=i, model=C.DIAG, window=100,
                  loss="tv_mse", dataset="cpu", target="all", seed=seed, mode=mode, sweep="claims",
                  init_from="", parent_run_id="", failure="", stopped=stopped)  # fmt: skip
    return RunRecord(**{**fields, **kw}, settings={"trainer.epochs": epochs})


def test_the_report_counts_how_the_trained_runs_ended():
    ends = ("plateau", "epochs", "epochs", "early_stopping", "cap")
    runs = [_run(i, s, seed=i) for i, s in enumerate(ends)]
    runs.append(_run(9, "", seed=0, mode="evaluate", dataset="sensor"))
    note = C.stop_note(runs)
    assert "5 trained runs" in note and "1 by early stopping" in note and "1 at a plateau" in note
    assert "3 at the step cap while still improving" in note
    assert C.stop_note([_run(0, "", seed=0, mode="evaluate", dataset="sensor")]) is None


def test_the_stop_count_covers_only_the_runs_the_claims_pair():
    # three seeds at 40 epochs, two older ones at 20 (all capped), and seed 0 at 40 run twice (forced)
    older = [_run(i, "epochs", seed=i, epochs=20) for i in range(2)]
    newer = [_run(10 + i, "plateau", seed=i, epochs=40) for i in range(3)]
    again = _run(20, "early_stopping", seed=0, epochs=40)
    notes = C.claims_table([])
    compared = C.comparable_runs([*older, *newer, again], None, notes)
    assert {r.run_id for r in compared} == {"r10", "r11", "r12", "r20"}
    assert any("2 finished runs not comparable left out: trainer.epochs=20" in n for n in notes.notes)
    note = C.stop_note(compared)  # the newest run of each configuration, as the claims pick them
    assert note.startswith("How the 3 trained runs ended: 1 by early stopping, 2 at a plateau"), note
    assert "0 at the step cap while still improving" in note
    assert C.stop_note([again]).startswith("How the 1 trained run ended:")


def _scored(i: int, model: str, seed: int, val: float, test: float) -> RunRecord:
    metrics = {f"{split}/{t}/smape": v for split, v in (("val", val), ("test", test))
               for t in ("i_d", "i_q", "torque")}  # fmt: skip
    return _run(i, "plateau", seed=seed, model=model, metrics=metrics)


def test_the_family_best_needs_every_member_at_a_seed():
    family = ["cnn_shallow", "cnn_deep"]
    runs = [_scored(0, "cnn_shallow", 0, 4.0, 4.5), _scored(1, "cnn_deep", 0, 3.0, 3.5),
            _scored(2, "cnn_shallow", 1, 4.0, 4.4)]  # fmt: skip  # seed 1: the deep CNN never ran
    side = C.family_side(runs, family, "best benchmark", "smape")
    assert side.values == {0: pytest.approx(3.5)}  # the deep CNN, best on validation at seed 0
    assert side.runs == {0: ["r1"]}
    assert "seed 0: Deep CNN" in side.detail and "missing at some: Deep CNN" in side.detail
    runs.append(_scored(3, "cnn_deep", 1, 5.0, 5.5))
    side = C.family_side(runs, family, "best benchmark", "smape")
    assert side.values == {0: pytest.approx(3.5), 1: pytest.approx(4.4)} and "missing" not in side.detail


def test_the_claims_read_the_output_protocol_table2_reads():
    # seed 0 has both a multi-output run and the three single-output runs: like Table 2, the singles
    single = [_run(i, "plateau", seed=0, target=t, metrics={f"{s}/{t}/smape": 2.0 for s in ("val", "test")})
              for i, t in enumerate(("i_d", "i_q", "torque"))]  # fmt: skip
    multi = _scored(5, C.DIAG, 0, 9.0, 9.0)
    side = C.model_side([*single, multi], C.DIAG, "smape")
    assert side.values == {0: pytest.approx(2.0)} and set(side.runs[0]) == {"r0", "r1", "r2"}
    assert C.model_side([multi], C.DIAG, "smape").values == {0: pytest.approx(9.0)}


def test_a_single_output_run_still_running_leaves_the_multi_output_runs_read_by_both():
    # the three single-output runs of seed 0, one of them still running: no finished single-output cell,
    # so the claims and Table 2 both read the multi-output run (they decide by one rule)
    from motorsweep.models import label
    from motorsweep.report.tables import reads_single_output, table2

    def diag_row(t):
        i = next(i for i, r in enumerate(t.rows) if str(r[0]).startswith(label(C.DIAG)))
        return t.rows[i][0], sorted(t.row_runs[i])

    metrics = {f"{split}/{t}/{m}": 2.0 for split in ("val", "test") for t in ("i_d", "i_q", "torque")
               for m in ("mae", "smape", "r2", "n_steps")} | {"n_params": 10.0}  # fmt: skip
    single = [_run(i, "plateau", seed=0, target=t, metrics=metrics, status=status)
              for i, (t, status) in enumerate((("i_d", "FINISHED"), ("i_q", "FINISHED"),
                                               ("torque", "RUNNING")))]  # fmt: skip
    multi = _run(5, "plateau", seed=0, metrics={k: 9.0 for k in metrics} | {
        k: v for k, v in metrics.items() if k.endswith(("n_steps", "n_params"))})  # fmt: skip
    assert not reads_single_output(single)
    assert C.model_side([*single, multi], C.DIAG, "smape").values == {0: pytest.approx(9.0)}
    name, runs = diag_row(table2([*single, multi]))
    assert name.endswith("†") and runs == ["r5"]
    single[2] = _run(2, "plateau", seed=0, target="torque", metrics=metrics)  # it finished
    assert reads_single_output(single)
    assert C.model_side([*single, multi], C.DIAG, "smape").values == {0: pytest.approx(2.0)}
    name, runs = diag_row(table2([*single, multi]))
    assert not name.endswith("†") and runs == ["r0", "r1", "r2"]


def test_a_value_that_is_not_finite_gives_no_interval_and_a_dash():
    from motorsweep.report.tables import DASH, Stat, cell_text

    verdict, why = C.verdict(C.Paired.of([0.9, math.nan, 0.8], [0.5, 0.6, 0.7]), "r2")
    assert verdict == "inconclusive" and "not finite" in why
    assert Stat.of([0.9, math.nan]) is None and cell_text(Stat.of([0.9, math.nan])) == DASH


@pytest.mark.parametrize("seed", range(5))
def test_the_p_value_is_the_paired_t_tests_and_agrees_with_the_interval(seed):
    from scipy.stats import ttest_rel

    rng = np.random.default_rng(seed)
    a, b = rng.normal(3.0, 0.5, 5), rng.normal(3.0, 0.5, 5) + rng.normal(0, 0.3, 5)
    p = C.Paired.of(list(a), list(b))
    pv = C.p_value(p, "smape")
    assert pv == pytest.approx(ttest_rel(a, b).pvalue, rel=1e-9)
    assert (pv < 0.05) == (C.verdict(p, "smape")[0] != "inconclusive")


def test_the_noninferiority_p_value_is_below_005_exactly_where_it_holds():
    # B's SMAPE 10 %: the margin is 0.5 points; the same intervals as the verdict test above
    for interval, verdict in [((0.2, 0.1, 0.4), "holds"), ((0.8, 0.6, 1.0), "contradicted"),
                              ((0.4, 0.1, 0.7), "inconclusive"), ((0.49, 0.48, 0.499), "holds")]:  # fmt: skip
        p = C.Paired(3, *interval)
        assert C.verdict(p, "smape", True, 10.0)[0] == verdict
        assert (C.p_value(p, "smape", True, 10.0) < 0.05) == (verdict == "holds"), interval
    assert math.isnan(C.p_value(C.Paired(1, 0.2, math.nan, math.nan), "smape"))


def test_holm_adjusts_step_down_and_skips_what_has_no_p():
    assert C.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])  # 3·0.01, 2·0.03, max(·, 0.04)
    out = C.holm([0.02, math.nan, 0.5, 0.001])
    assert out[0] == pytest.approx(0.04) and math.isnan(out[1]) and out[2] == 0.5 and out[3] == 0.003
    assert C.holm([0.6, 0.7]) == [1.0, 1.0]


def test_holm_runs_over_the_rows_of_one_claim_and_metric():
    def row(claim, metric, p):
        return C.ClaimRow(claim, "", metric, "a", "b", 5, 1.0, 1.0, 0.0, -1.0, 1.0, "holds", "", 0, None,
                          None, [], p_value=p)  # fmt: skip

    rows = C._adjust_within_claims([
        row("C1", "smape", 0.01), row("C1", "smape", 0.02), row("C1", "mae", 0.01),
        row("C2a", "smape", 0.01), row("C2c", "smape", 0.03), row("C3", "smape", 0.04),
    ])  # fmt: skip
    assert [r.p_holm for r in rows] == pytest.approx([0.02, 0.02, 0.01, 0.02, 0.03, 0.04])

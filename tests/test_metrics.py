"""Metrics and signal complexity on hand-computed examples (docs/reference.md §7)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from motorsweep.metrics import (
    METRIC_NAMES,
    MetricAccumulator,
    MetricWarning,
    draw_sc_smape,
    plot_sc_smape,
    regression_metrics,
    signal_complexity,
    signal_complexity_pairs,
)

# y = 0 1 2 3, yhat = 0 1.5 2 2: errors 0, 0.5, 0, -1.
#   MAE = 1.5/4 = 0.375; RMSE = sqrt(1.25/4)
#   SMAPE terms 0 (both 0), 0.5/2.5, 0, 1/5 -> 100 * 0.4 / 4 = 10 %
#   R² = 1 - 1.25 / 5 (mean 1.5, deviations² 2.25 + 0.25 + 0.25 + 2.25 = 5) = 0.75
Y = np.array([0.0, 1.0, 2.0, 3.0])
YHAT = np.array([0.0, 1.5, 2.0, 2.0])


def test_hand_example():
    m = regression_metrics(Y, YHAT)
    assert tuple(m) == METRIC_NAMES
    assert m["mae"] == pytest.approx(0.375)
    assert m["rmse"] == pytest.approx(math.sqrt(1.25 / 4))
    assert m["smape"] == pytest.approx(10.0)
    assert m["r2"] == pytest.approx(0.75)


def test_perfect_prediction_and_mean_predictor():
    m = regression_metrics(Y, Y)
    assert m == {"mae": 0.0, "rmse": 0.0, "smape": 0.0, "r2": 1.0}
    # Predicting the mean gives R² = 0; an opposite-sign prediction gives SMAPE 100 %.
    assert regression_metrics(Y, np.full(4, 1.5))["r2"] == pytest.approx(0.0)
    assert regression_metrics([1.0, -2.0], [-1.0, 2.0])["smape"] == pytest.approx(100.0)


def test_smape_zero_in_both_is_a_zero_term():
    # Both 0 everywhere: every term 0, no 0/0 NaN.  One side 0: the term is 1 (100 %).
    with pytest.warns(MetricWarning):  # constant target: R² NaN
        assert regression_metrics(np.zeros(3), np.zeros(3))["smape"] == 0.0
    # terms: 0 (0 vs 0), 1 (0 vs 2), 1/3 (1 vs 2) -> 100 * (4/3) / 3
    assert regression_metrics([0.0, 0.0, 1.0], [0.0, 2.0, 2.0])["smape"] == pytest.approx(400 / 9)


def test_constant_target_r2_is_nan_with_warning():
    with pytest.warns(MetricWarning, match="constant target"):
        m = regression_metrics(np.full(5, 2.0), np.array([2.0, 2.0, 2.0, 2.0, 3.0]))
    assert math.isnan(m["r2"])
    # The other metrics stay defined: MAE 1/5, SMAPE 100 * (1/5) / 5
    assert m["mae"] == pytest.approx(0.2) and m["smape"] == pytest.approx(4.0)
    # Even a perfect prediction of a constant does not get a made-up R² of 1.
    with pytest.warns(MetricWarning):
        assert math.isnan(regression_metrics(np.full(3, -1.0), np.full(3, -1.0))["r2"])


def test_nan_or_inf_in_prediction_raises_with_count_and_where():
    yhat = np.array([0.0, np.nan, 2.0, np.inf, np.nan])
    with pytest.raises(ValueError, match=r"y_pred has 3 non-finite value\(s\) \(2 NaN, 1 inf\).*1, 3, 4"):
        regression_metrics(np.arange(5.0), yhat)
    with pytest.raises(ValueError, match="y_true"):
        regression_metrics([0.0, np.nan], [0.0, 1.0])


def test_shape_errors():
    with pytest.raises(ValueError, match="length: 3 vs 2"):
        regression_metrics([1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="empty"):
        regression_metrics([], [])
    with pytest.raises(ValueError, match="1-D"):
        regression_metrics(np.zeros((4, 1)), np.zeros((4, 1)))
    with pytest.raises(ValueError, match="empty"):
        MetricAccumulator().compute()


def test_accumulator_over_chunks_equals_one_shot():
    rng = np.random.default_rng(0)
    # A current with a large offset and a small ripple: the case where sum(y²) - n·mean² loses digits.
    chunks = [(1000.0 + rng.normal(size=n), rng.normal(size=n)) for n in (7, 1, 0, 250, 42)]
    chunks = [(y, y + e) for y, e in chunks]
    acc = MetricAccumulator()
    for y, yhat in chunks:
        acc.update(y, yhat)
    y_all = np.concatenate([c[0] for c in chunks])
    yhat_all = np.concatenate([c[1] for c in chunks])
    one = regression_metrics(y_all, yhat_all)
    got = acc.compute()
    assert acc.count == y_all.size
    for k in METRIC_NAMES:
        assert got[k] == pytest.approx(one[k], rel=1e-12), k
    # R² against numpy's direct formula
    ref = 1 - np.sum((y_all - yhat_all) ** 2) / np.sum((y_all - y_all.mean()) ** 2)
    assert got["r2"] == pytest.approx(ref, rel=1e-10)
    # Merging two accumulators equals one over all chunks.
    a, b = MetricAccumulator(), MetricAccumulator()
    for i, (y, yhat) in enumerate(chunks):
        (a if i < 2 else b).update(y, yhat)
    merged = a.merge(b).compute()
    for k in METRIC_NAMES:
        assert merged[k] == pytest.approx(one[k], rel=1e-12), k


def test_accumulator_nan_names_global_index():
    acc = MetricAccumulator().update(np.zeros(10), np.zeros(10))
    with pytest.raises(ValueError, match=r"chunk 1.* 12"):
        acc.update(np.zeros(3), np.array([0.0, 0.0, np.nan]))


def test_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    m = regression_metrics(torch.tensor(Y, dtype=torch.float32), torch.tensor(YHAT))
    assert m["smape"] == pytest.approx(10.0)


def test_signal_complexity_hand_example():
    y = np.array([0.0, 1.0, 3.0, 3.0, 2.0, 2.0])  # |diffs| 1, 2, 0, 1, 0
    # windows of 3: [0,1,3] -> 1+2; [1,3,3] -> 2; [3,3,2] -> 1; [3,2,2] -> 1
    np.testing.assert_allclose(signal_complexity(y, window=3), [3.0, 2.0, 1.0, 1.0])
    np.testing.assert_allclose(signal_complexity(y, window=3, stride=2), [3.0, 1.0])
    np.testing.assert_allclose(signal_complexity(y, window=6), [4.0])
    # A flat window is exactly 0; windows never cross from one experiment to the next.
    assert signal_complexity(np.full(5, 7.0), window=5)[0] == 0.0
    np.testing.assert_allclose(signal_complexity([np.zeros(3), np.array([0.0, 5.0, 5.0])], window=3), [0, 5])
    with pytest.raises(ValueError, match="no window"):
        signal_complexity(np.zeros(3), window=4)
    with pytest.raises(ValueError, match="window"):
        signal_complexity(np.zeros(3), window=1)


def test_signal_complexity_matches_a_loop_over_windows():
    rng = np.random.default_rng(1)
    y = np.cumsum(rng.normal(size=1000))
    ref = [np.abs(np.diff(y[s : s + 100])).sum() for s in range(0, 901, 7)]
    np.testing.assert_allclose(signal_complexity(y, window=100, stride=7), ref, rtol=1e-9, atol=1e-9)


def test_pairs_keep_each_window_together_in_time_order():
    # Window 0 (steps 0-1): SC 4, badly predicted; window 1 (steps 1-2): SC 4, perfect; windows 2, 3 flat.
    # Sorting the two columns independently (the authors' notebook) would break these pairs.
    y = np.array([4.0, 0.0, 4.0, 4.0, 4.0])
    yhat = np.array([-4.0, 0.0, 4.0, 4.0, 2.0])
    sc, smape = signal_complexity_pairs(y, yhat, window=2)
    np.testing.assert_allclose(sc, [4.0, 4.0, 0.0, 0.0])
    # window SMAPE = (100/2) * sum of terms: (1 + 0), (0 + 0), (0 + 0), (0 + 2/6)
    np.testing.assert_allclose(smape, [50.0, 0.0, 0.0, 100 / 6])
    # Not sorted: SC decreases while SMAPE goes 50, 0, 0, 16.7.
    assert not np.all(np.diff(smape) >= 0)


def test_pairs_match_regression_metrics_per_window():
    rng = np.random.default_rng(2)
    y = [np.sin(np.linspace(0, 9, 300)), rng.normal(size=150)]
    yhat = [s + 0.1 * rng.normal(size=s.size) for s in y]
    sc, smape = signal_complexity_pairs(y, yhat, window=100, stride=10)
    starts = [(0, s) for s in range(0, 201, 10)] + [(1, s) for s in range(0, 51, 10)]
    assert sc.shape == smape.shape == (len(starts),)
    for k, (e, s) in enumerate(starts):
        assert smape[k] == pytest.approx(regression_metrics(y[e][s : s + 100], yhat[e][s : s + 100])["smape"])
        assert sc[k] == pytest.approx(np.abs(np.diff(y[e][s : s + 100])).sum())
    with pytest.raises(ValueError, match="non-finite"):
        signal_complexity_pairs(y[0], np.where(np.arange(300) == 5, np.nan, yhat[0]))


def test_plot_writes_png_and_pdf(tmp_path):
    rng = np.random.default_rng(3)
    y = np.cumsum(rng.normal(size=2000))
    mse = signal_complexity_pairs(y, y + rng.normal(size=y.size), window=100, stride=5)
    tv = signal_complexity_pairs(y, y + 0.5 * rng.normal(size=y.size), window=100, stride=5)
    pairs = {"i_q": [("MSE", *mse), ("TV-MSE", *tv)], "torque": [("MSE", *mse)]}
    paths = plot_sc_smape(pairs, tmp_path / "sub" / "sc_smape.png", bins=20)
    assert paths == [tmp_path / "sub" / "sc_smape.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and paths[0].stat().st_size > 1000
    both = plot_sc_smape(pairs, tmp_path / "sc_smape.pdf", bins=(10, 15))
    assert [p.suffix for p in both] == [".png", ".pdf"] and all(p.stat().st_size > 0 for p in both)
    with pytest.raises(ValueError, match=".png or .pdf"):
        plot_sc_smape(pairs, tmp_path / "x.svg")


def test_plot_layout_and_labels():
    sc, sm = np.array([0.0, 1.0, 2.0]), np.array([1.0, 5.0, 9.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. a LogNorm on empty data must not warn
        fig = draw_sc_smape({"i_d": [("sim", sc, sm), ("fine-tuned", sc, sm)], "torque": [("sim", sc, sm)]})
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in axes] == [
        "i_d: sim",
        "torque: sim",
        "i_d: fine-tuned",
        "torque: fine-tuned",
    ]
    assert axes[0].get_xlabel() == "signal complexity SC [A]"
    assert axes[1].get_xlabel() == "signal complexity SC [N·m]"
    assert axes[0].get_ylabel() == "window SMAPE [%]"

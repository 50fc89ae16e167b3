"""Whole-experiment prediction: which window scores which step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motorsweep.config import EvalConfig
from motorsweep.train.evaluate import predict_experiment, scored_steps


class Probe(torch.nn.Module):
    """seq2seq stand-in: echoes input channel 0 and reports each output's position in its window."""

    output_mode = "seq2seq"
    out_channels = 2

    def forward(self, x):
        pos = torch.arange(x.shape[-1], dtype=torch.float32).expand(x.shape[0], 1, x.shape[-1])
        return torch.cat([x[:, :1, :], pos], 1)


class Middle(torch.nn.Module):
    output_mode = "middle"
    out_channels = 1

    def forward(self, x):
        return x[:, :1, x.shape[-1] // 2]


@pytest.mark.parametrize("T,W", [(1000, 100), (1003, 37), (250, 200), (400, 5)])
def test_seq2seq_steps_come_from_the_window_centred_nearest(T, W):
    x = np.arange(T, dtype=np.float32)[:, None].repeat(3, 1)
    steps = np.arange(0, T, 3)
    out = predict_experiment(Probe(), x, W, steps, torch.device("cpu"), batch_size=5)
    assert np.array_equal(out[:, 0], steps.astype(np.float32))  # every step from a window holding it
    interior = (steps >= W // 2) & (steps < T - W // 2)
    edge = np.minimum(out[interior, 1], W - 1 - out[interior, 1])
    assert edge.min() >= W // 4 - 1  # never scored at a window's edge away from the experiment's ends


def test_middle_value_model_is_scored_on_the_window_centred_on_each_step():
    T, W = 600, 50
    x = np.arange(T, dtype=np.float32)[:, None].repeat(3, 1)
    steps = scored_steps(T, margin=100, step=7)
    out = predict_experiment(Middle(), x, W, steps, torch.device("cpu"), batch_size=11)
    assert np.array_equal(out[:, 0], steps.astype(np.float32))


def test_too_short_experiments_are_a_clear_error():
    with pytest.raises(ValueError, match="too short to score"):
        scored_steps(150, margin=100, step=1)


# ---- evaluate_split on models whose output is known -------------------------------------------------------


class Echo(torch.nn.Module):
    """Returns normalised input channel 0 (u_d) plus `offset` (normalised units), seq2seq or middle value."""

    def __init__(self, output_mode: str, offset: float = 0.0):
        super().__init__()
        self.output_mode, self.out_channels, self.offset = output_mode, 1, offset

    def forward(self, x):
        out = x[:, :1, :] + self.offset
        return out if self.output_mode == "seq2seq" else out[..., x.shape[-1] // 2]


def experiments_with_i_d_equal_to_u_d(n: int = 2, T: int = 700, seed: int = 0) -> list[np.ndarray]:
    """Random experiments (T, CHANNELS) whose i_d column is the u_d column: a model that echoes u_d
    predicts i_d exactly (both columns get the same min/max, so the same normalisation)."""
    from motorsweep.signals import CHANNELS

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = rng.normal(size=(T, len(CHANNELS))).cumsum(axis=0).astype(np.float32)
        x[:, CHANNELS.index("i_d")] = x[:, CHANNELS.index("u_d")]
        out.append(x)
    return out


@pytest.mark.parametrize("mode", ["seq2seq", "middle"])
def test_a_model_returning_the_true_target_scores_mae_0_and_r2_1(mode):
    from motorsweep.data import Normaliser
    from motorsweep.signals import CHANNELS
    from motorsweep.train.evaluate import evaluate_split

    exps = experiments_with_i_d_equal_to_u_d()
    norm = Normaliser.fit(exps, list(CHANNELS))
    s = evaluate_split(Echo(mode), exps, norm, EvalConfig(margin=50), window=40, targets=["i_d"])
    assert s.n_steps == 2 * (700 - 2 * 50) and s.n_experiments == 2
    m = s.metrics["i_d"]
    assert m["mae"] == pytest.approx(0.0, abs=1e-4) and m["rmse"] == pytest.approx(0.0, abs=1e-4)
    assert m["r2"] == pytest.approx(1.0, abs=1e-9) and m["smape"] == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("mode", ["seq2seq", "middle"])
def test_a_constant_offset_is_scored_in_physical_units(mode):
    from motorsweep.data import Normaliser
    from motorsweep.signals import CHANNELS
    from motorsweep.train.evaluate import evaluate_split

    exps = experiments_with_i_d_equal_to_u_d(seed=1)
    norm = Normaliser.fit(exps, list(CHANNELS))
    col = CHANNELS.index("i_d")
    lo = min(float(e[:, col].min()) for e in exps)
    hi = max(float(e[:, col].max()) for e in exps)
    offset_a = 0.1 * (hi - lo) / 2  # 0.1 in (-1, 1) units is 5 % of the range, in amperes
    s = evaluate_split(Echo(mode, 0.1), exps, norm, EvalConfig(margin=50, step=3), window=40, targets=["i_d"])
    m = s.metrics["i_d"]
    assert m["mae"] == pytest.approx(offset_a, rel=1e-4) and m["rmse"] == pytest.approx(offset_a, rel=1e-4)
    scored = np.concatenate([e[np.arange(50, 650, 3), col] for e in exps]).astype(np.float64)
    assert s.n_steps == len(scored)
    assert m["r2"] == pytest.approx(1 - offset_a**2 / scored.var(), rel=1e-4)
    smape = 100 * np.mean(offset_a / (np.abs(scored + offset_a) + np.abs(scored)))
    assert m["smape"] == pytest.approx(smape, rel=1e-3)


# ---- the fast paths give the reference's predictions --------------------------------------------------


@pytest.mark.parametrize("key,W,out", [("cnn_shallow", 52, 1), ("cnn_shallow", 100, 3), ("cnn_deep", 77, 1),
                                       ("cnn_deep", 200, 2), ("rnn_shallow", 5, 1), ("rnn_deep", 150, 3),
                                       ("lstm_shallow", 20, 1), ("lstm_deep", 101, 2)])
@pytest.mark.parametrize("step", [1, 3])
def test_the_fast_paths_predict_what_the_whole_model_predicts_window_by_window(key, W, out, step):
    from motorsweep.models import build_model, default_config

    torch.manual_seed(0)
    model = build_model(default_config(key), W, 3, out)
    T = 2000 + W
    x = np.random.default_rng(1).uniform(-1, 1, (T, 3)).astype(np.float32)
    steps = scored_steps(T, margin=100, step=step)
    ref = predict_experiment(model, x, W, steps, torch.device("cpu"), batch_size=256, fast=False)
    got = predict_experiment(model, x, W, steps, torch.device("cpu"), batch_size=256)
    assert got.shape == ref.shape == (len(steps), out)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5 * np.abs(ref).max())


@pytest.mark.parametrize("chunk", [1, 7, 64, 10_000])
def test_the_convnet_path_is_the_same_across_its_chunks_and_phases(chunk):
    from motorsweep.models import build_model, default_config
    from motorsweep.train.evaluate import _predict_convnet, convnet_plan

    torch.manual_seed(0)
    W = 70
    model = build_model(default_config("cnn_deep"), W, 3, 1).eval()
    plan = convnet_plan(model)
    assert plan is not None and plan.phases == 6  # strides 3, 2, 1, 1
    T = 700
    x = torch.as_tensor(np.random.default_rng(2).uniform(-1, 1, (3, T)).astype(np.float32))
    first, n = 13, T - W - 13 + 1  # every window from start 13 to the last one that fits
    with torch.inference_mode():
        ref = model(x.unfold(1, W, 1).permute(1, 0, 2)[first : first + n])
        got = _predict_convnet(model, plan, x, W, first, n, chunk=chunk)
    np.testing.assert_allclose(got.numpy(), ref.numpy(), rtol=1e-4, atol=1e-6)

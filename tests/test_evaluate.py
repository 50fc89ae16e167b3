"""Whole-experiment prediction: which window scores which step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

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

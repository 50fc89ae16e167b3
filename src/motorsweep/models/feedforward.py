"""Feed-forward benchmark (reference §5, `ffnn_shallow`, `ffnn_deep`): a window in, its middle value out."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def mlp(
    width: int,
    hidden: Sequence[int],
    out_features: int,
    dropout: float = 0.0,
    dropout_after: Sequence[int] | None = None,
) -> list[nn.Module]:
    """Linear+ReLU per hidden size, then a linear layer to `out_features` (the FFNNs and the CNN heads).

    `dropout_after`: the (0-based) hidden layers followed by Dropout(`dropout`); None = after every one.
    """
    layers: list[nn.Module] = []
    for i, size in enumerate(hidden):
        # in place: a Linear's backward does not need its output, and the step skips writing a copy
        # (6 % of an FFNN step, 11-16 % of the RNN/LSTM ones, whose head runs on every time step)
        layers += [nn.Linear(width, size), nn.ReLU(inplace=True)]
        if dropout > 0 and (dropout_after is None or i in dropout_after):
            layers.append(nn.Dropout(dropout))
        width = size
    layers.append(nn.Linear(width, out_features))
    return layers


class FeedForward(nn.Module):
    """Flatten (channel-major) -> Linear+ReLU per hidden size -> Linear to the outputs.

    Input (B, C_in, W); output (B, C_out): the prediction for time index W // 2.
    `dropout_after` lists the (0-based) hidden layers followed by Dropout(`dropout`): the paper's shallow
    model drops after its second hidden layer (512 units).
    """

    output_mode = "middle"

    def __init__(
        self,
        window: int,
        in_channels: int,
        out_channels: int,
        hidden: Sequence[int],
        dropout: float = 0.5,
        dropout_after: Sequence[int] = (1,),
    ):
        super().__init__()
        self.window, self.in_channels, self.out_channels = window, in_channels, out_channels
        self.net = nn.Sequential(*mlp(in_channels * window, hidden, out_channels, dropout, dropout_after))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, W) -> (B, C_out)."""
        if x.shape[1:] != (self.in_channels, self.window):
            raise ValueError(
                f"FeedForward was built for inputs (B, {self.in_channels}, {self.window}), "
                f"got {tuple(x.shape)}"
            )
        # (B, C, W) contiguous flattens channel-major: all of channel 0's window, then channel 1's, ...
        return self.net(x.reshape(x.shape[0], -1))

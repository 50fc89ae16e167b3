"""Feed-forward benchmark (reference §5, `ffnn_shallow`, `ffnn_deep`): a window in, its middle value out."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .. import mt19937


class Dropout(nn.Dropout):
    """nn.Dropout that draws the same mask on CPU, 6x faster.

    On CPU, F.dropout draws its mask with `bernoulli_`, element by element (1.6 ms for a 256 x 512
    batch, 19 % of an FFNN step at 2 threads). `bernoulli_(q)` compares one float64 uniform draw per
    element with q; `mt19937.mask` runs the generator's own stream for those draws in numba, a block of
    624 words at a time (0.25 ms; `uniform_` and a compare, the fallback, take 0.6). The identical mask,
    output and gradient, and the generator in the identical state after. CUDA (whose fused kernel is
    fast) and in-place use take nn.Dropout's path.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.inplace or x.device.type != "cpu" or not 0 < self.p < 1:
            return super().forward(x)
        keep = 1.0 - self.p
        # as F.dropout: a 0/1 mask in x's dtype divided by keep, then a multiply (backward: grad * noise)
        noise = mt19937.mask(tuple(x.shape), keep, x.dtype)
        if noise is None:
            noise = torch.empty(x.shape, dtype=torch.float64).uniform_().lt_(keep).to(x.dtype).div_(keep)
        return x * noise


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
            layers.append(Dropout(dropout))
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

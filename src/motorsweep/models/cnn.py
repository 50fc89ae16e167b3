"""CNN benchmark (docs/reference.md §5, `cnn_*`) and the length arithmetic of unpadded convolutions."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from motorsweep.config import min_conv_window  # noqa: F401  (re-exported: encdec, registry)
from motorsweep.models.feedforward import mlp
from motorsweep.models.nhwc import Conv1d, Flatten, to_nhwc


def conv_lengths(window: int, kernels: Sequence[int], strides: Sequence[int]) -> list[int]:
    """Sequence length after each unpadded Conv1d: [W, L_1, ..., L_n] (a value < 1 means too short)."""
    lengths = [window]
    for k, s in zip(kernels, strides, strict=True):
        lengths.append((lengths[-1] - k) // s + 1)
    return lengths


def conv_stack(in_channels: int, channels: Sequence[int], kernels: Sequence[int], strides: Sequence[int],
               gemm: str = "none"):
    """Conv1d + ReLU per layer (no padding), as an nn.ModuleList of nn.Sequential(conv, relu); the
    Conv1d also runs channels-last maps (`nhwc`), with `gemm` GEMMs in place of oneDNN's kernels where
    those pay (`nhwc.Conv1d`)."""
    layers, c_in = nn.ModuleList(), in_channels
    for c, k, s in zip(channels, kernels, strides, strict=True):
        # ReLU in place: a convolution's backward needs its input, not its output
        layers.append(nn.Sequential(Conv1d(c_in, c, k, stride=s, gemm=gemm), nn.ReLU(inplace=True)))
        c_in = c
    return layers


class ConvNet(nn.Module):
    """Conv1d+ReLU stack -> flatten -> Linear+ReLU per head size -> Linear to the outputs.

    Input (B, C_in, W); output (B, C_out): the prediction for time index W // 2. The flatten size
    channels[-1] * L_n follows from W (the authors hard-coded it for W = 100).
    """

    output_mode = "middle"

    def __init__(
        self,
        window: int,
        in_channels: int,
        out_channels: int,
        channels: Sequence[int],
        kernels: Sequence[int],
        strides: Sequence[int],
        head: Sequence[int] = (128,),
        dropout: float = 0.0,
    ):
        super().__init__()
        if window < min_conv_window(kernels, strides):
            raise ValueError(
                f"ConvNet needs a window of at least {min_conv_window(kernels, strides)}, got {window}"
            )
        self.window, self.in_channels, self.out_channels = window, in_channels, out_channels
        # the GEMM path: these short strided maps (31 -> 7 steps at W = 100) are where oneDNN's AVX2
        # kernels lose; the encoder-decoders' long stride-1 maps gained nothing from it (0.93-1.16x) and take
        # only the GEMM weight gradient (`nhwc.Conv1d`, gemm="weights")
        self.convs = conv_stack(in_channels, channels, kernels, strides, gemm="full")
        width = channels[-1] * conv_lengths(window, kernels, strides)[-1]
        self.head = nn.Sequential(Flatten(), *mlp(width, head, out_channels, dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, W) -> (B, C_out)."""
        if x.shape[1:] != (self.in_channels, self.window):
            raise ValueError(
                f"ConvNet was built for inputs (B, {self.in_channels}, {self.window}), got {tuple(x.shape)}"
            )
        x = to_nhwc(x)  # channels last, as the encoder-decoders (5 % faster steps here)
        for conv in self.convs:
            x = conv(x)
        return self.head(x.squeeze(2))  # Flatten reads (C, L) in channel-major order whatever the layout

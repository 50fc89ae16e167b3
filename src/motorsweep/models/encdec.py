"""The paper's encoder-decoder family (docs/reference.md §5, the six `encdec_*` models) as one module.

Encoder: unpadded Conv1d+ReLU layers, lengths W -> L_1 -> ... -> L_n (x_k: the output of layer k).
Decoder: ConvTranspose1d layers mirroring the encoder back to length W, ReLU after all but the last.
The variants differ only in what each decoder layer receives besides the previous decoder output:

* `skip: none`      nothing (Shallow / Deep EncDec);
* `skip: plain`     x_k, concatenated on channels (Skip); the bottleneck layer takes x_n alone;
* `skip: recurrent` r_k = RNN_k(x_k), an RNN over time on every encoder output, bottleneck included
  (cat[x_n, r_n]); `recurrence: rnn` is nn.RNN (tanh, C_k -> C_k, optionally bidirectional),
  `recurrence: diag` the diagonal bidirectional RNN of `diag_rnn` (shared or per-direction weights).

The forward runs channels last (`nhwc`): a (B, C, 1, L) map is a (B, L, C) array, which the
recurrences read and write with no transposes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from . import elman
from .cnn import conv_lengths, conv_stack, min_conv_window
from .diag_rnn import DiagBiRNN
from .nhwc import ConvTranspose1d, to_nhwc

SKIPS = ("none", "plain", "recurrent")
RECURRENCES = ("rnn", "diag")


class RNNSkip(nn.Module):
    """tanh nn.RNN over time on a (B, C, L) feature map -> (B, C * directions, L).

    A channels-last map (the encoder-decoder's) is a (B, L, C) array already: no copies either way."""

    def __init__(self, channels: int, bidirectional: bool):
        super().__init__()
        self.rnn = nn.RNN(channels, channels, batch_first=True, bidirectional=bidirectional)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.transpose(1, 2)
        if elman.supported(self.rnn, x):  # CPU: fewer ops per time step (`elman`)
            return elman.batch_major(self.rnn, x).transpose(1, 2)
        # nn.RNN's output may be time-major viewed batch-first: made batch-major, it is channels last
        # again, so the concatenation and the next convolution stay channels last
        return self.rnn(x)[0].contiguous().transpose(1, 2)


class EncoderDecoder(nn.Module):
    """Conv encoder, optional (recurrent) skips, ConvTranspose decoder. (B, C_in, W) -> (B, C_out, W).

    With every stride 1 (the paper's models) any W >= `min_window` works; with larger strides the
    decoder's output_padding is fitted to the window given here and inputs must have exactly that length.
    """

    output_mode = "seq2seq"

    def __init__(
        self,
        window: int,
        in_channels: int,
        out_channels: int,
        channels: Sequence[int] = (32, 64, 128, 256),
        kernels: Sequence[int] = (10, 7, 5, 3),
        strides: Sequence[int] = (1, 1, 1, 1),
        skip: str = "none",
        recurrence: str = "rnn",
        bidirectional: bool = False,
        diag_shared: bool = True,
        diag_u_std: float = 0.01,
        diag_impl: str = "fast",
    ):
        super().__init__()
        if skip not in SKIPS or recurrence not in RECURRENCES:
            raise ValueError(f"skip must be one of {SKIPS} and recurrence one of {RECURRENCES}")
        if skip == "recurrent" and recurrence == "diag" and not bidirectional:
            raise ValueError("the diagonal recurrence is bidirectional only: set bidirectional: true")
        self.min_window = min_conv_window(kernels, strides)
        if window < self.min_window:
            raise ValueError(f"EncoderDecoder needs a window of at least {self.min_window}, got {window}")
        self.window, self.in_channels, self.out_channels = window, in_channels, out_channels
        self.skip, self.fixed_length = skip, any(s != 1 for s in strides)
        n = len(channels)
        lengths = conv_lengths(window, kernels, strides)

        self.encoder = conv_stack(in_channels, channels, kernels, strides, gemm="weights")

        # what each level adds to its decoder layer's input, in channels
        if skip == "recurrent":
            directions = 2 if bidirectional else 1
            if recurrence == "rnn":
                self.skips = nn.ModuleList(RNNSkip(c, bidirectional) for c in channels)
            else:
                self.skips = nn.ModuleList(DiagBiRNN(c, diag_shared, diag_u_std, diag_impl) for c in channels)
            extra = [c * directions for c in channels]
        elif skip == "plain":
            extra = list(channels[:-1]) + [0]  # x_n already is the bottleneck's input
        else:
            extra = [0] * n

        # decoder layer j undoes encoder layer k = n-1-j: length L_{k+1} -> L_k
        self.decoder = nn.ModuleList()
        c_prev = channels[-1]
        for k in reversed(range(n)):
            c_out = channels[k - 1] if k > 0 else out_channels
            # output_padding recovers the lengths that a strided conv's floor division dropped
            pad = lengths[k] - ((lengths[k + 1] - 1) * strides[k] + kernels[k])
            deconv = ConvTranspose1d(
                c_prev + extra[k], c_out, kernels[k], stride=strides[k], output_padding=pad
            )
            self.decoder.append(nn.Sequential(deconv, nn.ReLU(inplace=True)) if k > 0 else deconv)
            c_prev = c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, W) -> (B, C_out, W)."""
        if x.shape[1] != self.in_channels or x.shape[2] < self.min_window:
            raise ValueError(
                f"EncoderDecoder expects (B, {self.in_channels}, W >= {self.min_window}), "
                f"got {tuple(x.shape)}"
            )
        if self.fixed_length and x.shape[2] != self.window:
            raise ValueError(f"this strided EncoderDecoder was built for W = {self.window}, got {x.shape[2]}")
        feats = []
        x = to_nhwc(x)
        for conv in self.encoder:
            x = conv(x)
            feats.append(x)
        if self.skip == "recurrent":
            skips = [rnn(f.squeeze(2)).unsqueeze(2) for rnn, f in zip(self.skips, feats, strict=True)]
        elif self.skip == "plain":
            skips = feats[:-1] + [None]
        else:
            skips = [None] * len(feats)
        y = feats[-1]
        for deconv, s in zip(self.decoder, reversed(skips), strict=True):
            y = deconv(y if s is None else torch.cat((y, s), dim=1))
        return y.squeeze(2).contiguous()

"""RNN and LSTM benchmarks (docs/reference.md §5, `rnn_*`, `lstm_*`): one prediction per time step."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from . import elman, lstm
from .isa import cpu_avx2_widest, cpu_bf16_native
from .step_head import step_head


def small_rnns_pay() -> bool:
    """Whether the benchmarks' small RNNs and LSTMs train faster on `elman`'s and `lstm`'s paths than in
    nn.RNN's and nn.LSTM's: measured on an AVX2 CPU (AMD's Zen 3); elsewhere PyTorch's modules run."""
    return cpu_avx2_widest()


class RecurrentNet(nn.Module):
    """Stacked nn.RNN / nn.LSTM over the window, then the same small MLP at every step.

    Input (B, C_in, W); output (B, C_out, W). The head is Linear(hidden, head[0]) + ReLU ... -> Linear to
    C_out, applied per time step (the paper's "1 Recurrent -> 2 Linear"). The recurrent layers keep their
    own nonlinearity (ReLU for the paper's RNN, the gates for the LSTM).
    """

    output_mode = "seq2seq"

    def __init__(
        self,
        cell: str,
        in_channels: int,
        out_channels: int,
        hidden_size: int = 32,
        num_layers: int = 1,
        head: Sequence[int] = (256,),
        nonlinearity: str = "relu",
        dropout: float = 0.0,
    ):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        kwargs = dict(num_layers=num_layers, batch_first=True, dropout=dropout if num_layers > 1 else 0.0)
        if cell == "rnn":
            self.rnn = nn.RNN(in_channels, hidden_size, nonlinearity=nonlinearity, **kwargs)
        elif cell == "lstm":
            self.rnn = nn.LSTM(in_channels, hidden_size, **kwargs)
        else:
            raise ValueError(f"cell must be 'rnn' or 'lstm', got {cell!r}")
        layers: list[nn.Module] = []
        width = hidden_size
        for size in head:
            layers += [nn.Linear(width, size), nn.ReLU(inplace=True)]  # as in `feedforward.mlp`
            width = size
        layers.append(nn.Linear(width, out_channels))
        self.head = nn.Sequential(*layers)

    def recurrence(self, x: torch.Tensor) -> torch.Tensor:
        """The recurrent layers' output h (B, L, hidden) for x (B, L, C_in)."""
        if elman.supported(self.rnn, x) and small_rnns_pay():
            return elman.time_major(self.rnn, x)  # the layout nn.RNN gives on CPU, time-major memory
        if lstm.supported(self.rnn, x) and small_rnns_pay():
            return lstm.time_major(self.rnn, x)  # likewise nn.LSTM's
        cpu_autocast = x.device.type == "cpu" and torch.is_autocast_enabled("cpu")
        if isinstance(self.rnn, nn.LSTM) and cpu_autocast and not cpu_bf16_native():
            # CPU autocast sends nn.LSTM to oneDNN's bf16 LSTM, which CPUs without bf16 (AVX2 ones) lack:
            # the call fails there. Such a CPU runs the LSTM in float32, as it computes bf16 anyway.
            with torch.autocast("cpu", enabled=False):
                return self.rnn(x.float())[0]
        return self.rnn(x)[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, W) -> (B, C_out, W)."""
        h = self.recurrence(x.transpose(1, 2))  # (B, W, hidden)
        return step_head(self.head, h).transpose(1, 2)  # on CPU with a fused backward (`step_head`)

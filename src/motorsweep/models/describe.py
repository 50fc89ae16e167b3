"""Table 1 of the paper from the modules themselves: one row per layer, plus a one-line summary.

`describe(model)` runs one dummy window through the model with forward hooks, so rows come in execution
order with the real output shapes; activations and dropout that follow a layer are folded into its row.
Nothing here is typed per model: a change in a model's config shows up in its description.
"""

from __future__ import annotations

import torch
from torch import nn

from . import elman, lstm, step_head
from .diag_rnn import DiagBiRNN
from .encdec import RNNSkip

_KINDS = {
    nn.Linear: "Linear",
    nn.Conv1d: "Conv",
    nn.ConvTranspose1d: "ConvTranspose",
    nn.RNN: "RNN",
    nn.LSTM: "LSTM",
    DiagBiRNN: "DiagBiRNN",
}
_FOLDED = (nn.ReLU, nn.Tanh, nn.Dropout)


def _kind(m: nn.Module) -> str | None:
    """The row kind of a layer (a subclass such as nhwc.Conv1d is its nn base's kind), None otherwise."""
    return next((_KINDS[t] for t in type(m).__mro__ if t in _KINDS), None)


def _layers(model: nn.Module) -> dict[nn.Module, nn.Module]:
    """Module to hook -> the layer its row describes. An RNN skip connection is hooked as a whole (on CPU
    its nn.RNN's parameters run without the module's forward, `elman`) and described as its nn.RNN."""
    wrapped = {m.rnn: m for m in model.modules() if isinstance(m, RNNSkip)}
    return {wrapped.get(m, m): m for m in model.modules() if _kind(m)}


def _spec(m: nn.Module) -> str:
    """Sizes of a layer in the paper's terms, e.g. "3→32, k=10, s=1"."""
    if isinstance(m, nn.Linear):
        return f"{m.in_features}→{m.out_features}"
    if isinstance(m, nn.Conv1d | nn.ConvTranspose1d):
        text = f"{m.in_channels}→{m.out_channels}, k={m.kernel_size[0]}, s={m.stride[0]}"
        if isinstance(m, nn.ConvTranspose1d) and m.output_padding[0]:
            text += f", output_padding={m.output_padding[0]}"
        return text
    if isinstance(m, nn.RNN | nn.LSTM):
        text = f"{m.input_size}→{m.hidden_size}"
        if m.num_layers > 1:
            text += f" ×{m.num_layers} layers"
        if isinstance(m, nn.RNN):
            text += f", {m.nonlinearity}"
        return text + (", bidirectional" if m.bidirectional else "")
    if isinstance(m, DiagBiRNN):
        weights = "shared" if m.shared else "per-direction"
        return f"{m.channels}→{m.channels}, diagonal, bidirectional, {weights} w,u,b"
    return ""


def _activation(m: nn.Module) -> str:
    return f"Dropout({m.p})" if isinstance(m, nn.Dropout) else type(m).__name__


def describe(model: nn.Module, window: int | None = None) -> list[dict]:
    """Rows of the architecture in execution order.

    Each row: {"module": qualified name, "layer": kind (Linear, Conv, ConvTranspose, RNN, LSTM,
    DiagBiRNN), "size": e.g. "3→32, k=10, s=1", "then": activations/dropout applied right after (e.g.
    "ReLU", "" for a linear output), "output": output shape without the batch, e.g. "32×91",
    "params": parameter count, "count": layers the row stands for (num_layers of a stacked RNN)}.
    `window` defaults to the model's own `.window`.
    """
    window = window or getattr(model, "window", None) or 100
    param = next(model.parameters())
    x = torch.zeros(1, model.in_channels, window, device=param.device, dtype=param.dtype)
    rows: list[dict] = []
    names = {m: n for n, m in model.named_modules()}
    layers = _layers(model)

    def hook(m: nn.Module, _inputs, output) -> None:
        if isinstance(m, _FOLDED):
            if rows:
                rows[-1]["then"] = ", ".join(filter(None, (rows[-1]["then"], _activation(m))))
            return
        out = output[0] if isinstance(output, tuple) else output
        if out.dim() == 4:  # a channels-last (1, C, 1, L) map (`nhwc`)
            out = out.squeeze(2)
        if isinstance(m, nn.RNN | nn.LSTM) or (isinstance(m, nn.Linear) and out.dim() == 3):
            out = out.transpose(1, 2)  # per-step (1, L, C) -> (1, C, L), the convolutions' convention
        layer = layers[m]
        rows.append(
            {
                "module": names[layer],
                "layer": _kind(layer),
                "size": _spec(layer),
                "then": "",
                "output": "×".join(str(s) for s in out.shape[1:]),
                "params": sum(p.numel() for p in layer.parameters()),
                "count": getattr(layer, "num_layers", 1),  # a stacked nn.RNN/nn.LSTM is several layers
            }
        )

    handles = [
        m.register_forward_hook(hook) for m in model.modules() if m in layers or isinstance(m, _FOLDED)
    ]
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad(), step_head.unfused(), elman.plain(), lstm.plain():  # the modules run: hooks fire
            model(x)
    finally:
        model.train(was_training)
        for h in handles:
            h.remove()
    return rows


def summarize(model: nn.Module) -> dict:
    """One Table 1 row: {"architecture": e.g. "3 Conv → 2 Linear", "input": "Flattened vector" or
    "Channelized", "output": "Middle value" or "Same length as input", "params": total count}."""
    rows = describe(model)
    groups: list[list] = []  # runs of consecutive layers of one kind, e.g. [["Conv", 3], ["Linear", 2]]
    for r in rows:
        if groups and groups[-1][0] == r["layer"]:
            groups[-1][1] += r["count"]
        else:
            groups.append([r["layer"], r["count"]])
    flat = rows and rows[0]["layer"] == "Linear"
    return {
        "architecture": " → ".join(f"{n} {kind}" for kind, n in groups),
        "input": "Flattened vector" if flat else "Channelized",
        "output": "Middle value" if model.output_mode == "middle" else "Same length as input",
        "params": sum(p.numel() for p in model.parameters()),
    }

"""The 14 networks of the paper (docs/reference.md §5) and their registry.

`build_model(model_cfg, window, in_channels=3, out_channels=1)` is the only way the rest of motorsweep
makes a model; `conf/model/<key>.yaml` holds each model's hyperparameters.
"""

from .describe import describe, summarize
from .diag_rnn import DiagBiRNN, diag_birnn, diag_birnn_reference
from .registry import (
    MODELS,
    ModelConfigError,
    WindowTooSmallError,
    build_model,
    default_config,
    family,
    label,
    min_window,
    model_config,
)

__all__ = [
    "MODELS",
    "DiagBiRNN",
    "ModelConfigError",
    "WindowTooSmallError",
    "build_model",
    "default_config",
    "describe",
    "diag_birnn",
    "diag_birnn_reference",
    "family",
    "label",
    "min_window",
    "model_config",
    "summarize",
]

"""The model registry: the one place that maps a model key to its config, family, label and builder.

`build_model(model_cfg, window, in_channels, out_channels)` builds any of the 14 models (docs/reference.md §5)
from a mapping such as `conf/model/<key>.yaml`: `name: <key>` plus that model's hyperparameters. Each key
has a dataclass holding its defaults (the yaml files mirror them); the mapping is merged onto it with
OmegaConf structured configs, so a misspelt key or a wrong type fails here, naming the key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from torch import nn

from .cnn import ConvNet, min_conv_window
from .encdec import RECURRENCES, SKIPS, EncoderDecoder
from .feedforward import FeedForward
from .recurrent import RecurrentNet


class ModelConfigError(ValueError):
    """A model config names an unknown model, has an unknown key, a wrong type or a bad value."""


class WindowTooSmallError(ModelConfigError):
    """The window is shorter than the smallest one the model accepts."""


def _list(*values: int):
    return field(default_factory=lambda: list(values))


def _check_lengths(cfg: Any, *names: str) -> None:
    sizes = {n: len(getattr(cfg, n)) for n in names}
    if len(set(sizes.values())) != 1 or 0 in sizes.values():
        raise ModelConfigError(
            f"{cfg.name}: {', '.join(names)} must be non-empty and of equal length, got {sizes}"
        )


# ---- per-family configs (defaults = the shallow paper model) and per-key defaults -------------------------


@dataclass
class FFNNConfig:
    name: str = "ffnn_shallow"
    hidden: list[int] = _list(1024, 512, 256)  # units per hidden layer
    dropout: float = 0.5
    dropout_after: list[int] = _list(1)  # 0-based hidden layers followed by dropout


@dataclass
class FFNNDeepConfig(FFNNConfig):
    name: str = "ffnn_deep"
    hidden: list[int] = _list(1024, 512, 256, 128)


@dataclass
class RNNConfig:
    name: str = "rnn_shallow"
    hidden_size: int = 32
    num_layers: int = 1
    nonlinearity: str = "relu"  # nn.RNN's: relu or tanh
    head: list[int] = _list(256)  # per-step hidden layers after the recurrence
    dropout: float = 0.0  # between stacked recurrent layers

    def __post_init__(self):
        if self.nonlinearity not in ("relu", "tanh"):
            raise ModelConfigError(
                f"{self.name}: nonlinearity must be relu or tanh, got {self.nonlinearity!r}"
            )


@dataclass
class RNNDeepConfig(RNNConfig):
    name: str = "rnn_deep"
    num_layers: int = 2


@dataclass
class LSTMConfig:
    name: str = "lstm_shallow"
    hidden_size: int = 32
    num_layers: int = 1
    head: list[int] = _list(256)
    dropout: float = 0.0


@dataclass
class LSTMDeepConfig(LSTMConfig):
    name: str = "lstm_deep"
    num_layers: int = 2


@dataclass
class CNNConfig:
    name: str = "cnn_shallow"
    channels: list[int] = _list(64, 128, 256)
    kernels: list[int] = _list(10, 7, 5)
    strides: list[int] = _list(3, 2, 1)
    head: list[int] = _list(128)  # hidden layers after the flatten
    dropout: float = 0.0  # after each head layer

    def __post_init__(self):
        _check_lengths(self, "channels", "kernels", "strides")


@dataclass
class CNNDeepConfig(CNNConfig):
    name: str = "cnn_deep"
    channels: list[int] = _list(64, 128, 256, 256)
    kernels: list[int] = _list(10, 7, 5, 3)
    strides: list[int] = _list(3, 2, 1, 1)


@dataclass
class EncDecConfig:
    name: str = "encdec_shallow"
    channels: list[int] = _list(32, 64, 128, 256)  # encoder; the decoder mirrors it
    kernels: list[int] = _list(10, 7, 5, 3)
    strides: list[int] = _list(1, 1, 1, 1)
    skip: str = "none"  # none | plain | recurrent
    recurrence: str = "rnn"  # with skip=recurrent: rnn (nn.RNN, tanh) | diag (diagonal, bidirectional)
    bidirectional: bool = False
    diag_shared: bool = True  # diag: one (w, u, b) for both directions (the published count)
    diag_u_std: float = 0.01  # diag: u ~ N(0, diag_u_std^2) at init
    diag_impl: str = "fast"  # diag: fast | reference (step by step, for tests and the bench)

    def __post_init__(self):
        _check_lengths(self, "channels", "kernels", "strides")
        for key, allowed in (
            ("skip", SKIPS),
            ("recurrence", RECURRENCES),
            ("diag_impl", ("fast", "reference")),
        ):
            if getattr(self, key) not in allowed:
                raise ModelConfigError(
                    f"{self.name}: {key} must be one of {allowed}, got {getattr(self, key)!r}"
                )
        if self.skip == "recurrent" and self.recurrence == "diag" and not self.bidirectional:
            raise ModelConfigError(f"{self.name}: the diagonal recurrence is bidirectional only")


@dataclass
class EncDecDeepConfig(EncDecConfig):
    name: str = "encdec_deep"
    channels: list[int] = _list(32, 64, 128, 256, 512)
    kernels: list[int] = _list(10, 7, 5, 3, 3)
    strides: list[int] = _list(1, 1, 1, 1, 1)


@dataclass
class EncDecSkipConfig(EncDecConfig):
    name: str = "encdec_skip"
    skip: str = "plain"


@dataclass
class EncDecRNNSkipConfig(EncDecConfig):
    name: str = "encdec_rnn_skip"
    skip: str = "recurrent"


@dataclass
class EncDecBiRNNSkipConfig(EncDecConfig):
    name: str = "encdec_birnn_skip"
    skip: str = "recurrent"
    bidirectional: bool = True


@dataclass
class EncDecDiagBiRNNSkipConfig(EncDecConfig):
    name: str = "encdec_diag_birnn_skip"
    skip: str = "recurrent"
    recurrence: str = "diag"
    bidirectional: bool = True


# ---- builders: (typed config, window, in_channels, out_channels) -> module ---------------------------------


def _ffnn(c: FFNNConfig, window: int, c_in: int, c_out: int) -> nn.Module:
    return FeedForward(window, c_in, c_out, c.hidden, c.dropout, c.dropout_after)


def _rnn(c: RNNConfig, window: int, c_in: int, c_out: int) -> nn.Module:
    return RecurrentNet("rnn", c_in, c_out, c.hidden_size, c.num_layers, c.head, c.nonlinearity, c.dropout)


def _lstm(c: LSTMConfig, window: int, c_in: int, c_out: int) -> nn.Module:
    return RecurrentNet("lstm", c_in, c_out, c.hidden_size, c.num_layers, c.head, dropout=c.dropout)


def _cnn(c: CNNConfig, window: int, c_in: int, c_out: int) -> nn.Module:
    return ConvNet(window, c_in, c_out, c.channels, c.kernels, c.strides, c.head, c.dropout)


def _encdec(c: EncDecConfig, window: int, c_in: int, c_out: int) -> nn.Module:
    return EncoderDecoder(
        window, c_in, c_out, c.channels, c.kernels, c.strides, c.skip, c.recurrence,
        c.bidirectional, c.diag_shared, c.diag_u_std, c.diag_impl,
    )  # fmt: skip


def _any_window(c: Any) -> int:
    return 1


def _conv_window(c: Any) -> int:
    return min_conv_window(c.kernels, c.strides)


@dataclass(frozen=True)
class ModelEntry:
    key: str
    label: str  # for the report's tables
    family: str  # ffnn | rnn | lstm | cnn | encdec
    config: type
    build: Callable[[Any, int, int, int], nn.Module]
    min_window: Callable[[Any], int]


_ENTRIES = [
    ModelEntry("ffnn_shallow", "Shallow Feed-Forward", "ffnn", FFNNConfig, _ffnn, _any_window),
    ModelEntry("ffnn_deep", "Deep Feed-Forward", "ffnn", FFNNDeepConfig, _ffnn, _any_window),
    ModelEntry("rnn_shallow", "Shallow RNN", "rnn", RNNConfig, _rnn, _any_window),
    ModelEntry("rnn_deep", "Deep RNN", "rnn", RNNDeepConfig, _rnn, _any_window),
    ModelEntry("lstm_shallow", "Shallow LSTM", "lstm", LSTMConfig, _lstm, _any_window),
    ModelEntry("lstm_deep", "Deep LSTM", "lstm", LSTMDeepConfig, _lstm, _any_window),
    ModelEntry("cnn_shallow", "Shallow CNN", "cnn", CNNConfig, _cnn, _conv_window),
    ModelEntry("cnn_deep", "Deep CNN", "cnn", CNNDeepConfig, _cnn, _conv_window),
    ModelEntry("encdec_shallow", "Shallow EncDec", "encdec", EncDecConfig, _encdec, _conv_window),
    ModelEntry("encdec_deep", "Deep EncDec", "encdec", EncDecDeepConfig, _encdec, _conv_window),
    ModelEntry("encdec_skip", "Skip", "encdec", EncDecSkipConfig, _encdec, _conv_window),
    ModelEntry("encdec_rnn_skip", "RNN-Skip", "encdec", EncDecRNNSkipConfig, _encdec, _conv_window),
    ModelEntry("encdec_birnn_skip", "BiRNN-Skip", "encdec", EncDecBiRNNSkipConfig, _encdec, _conv_window),
    ModelEntry(
        "encdec_diag_birnn_skip", "DiagBiRNN-Skip", "encdec", EncDecDiagBiRNNSkipConfig, _encdec, _conv_window
    ),
]
MODELS: dict[str, ModelEntry] = {e.key: e for e in _ENTRIES}


def _entry(key: str) -> ModelEntry:
    if key not in MODELS:
        raise ModelConfigError(f"unknown model {key!r}; available: {', '.join(MODELS)}")
    return MODELS[key]


def family(key: str) -> str:
    """ffnn, rnn, lstm, cnn or encdec."""
    return _entry(key).family


def label(key: str) -> str:
    """Human name for tables, e.g. "Shallow Feed-Forward", "DiagBiRNN-Skip"."""
    return _entry(key).label


def default_config(key: str) -> DictConfig:
    """The defaults of model `key` as a DictConfig (what `conf/model/<key>.yaml` holds)."""
    return OmegaConf.structured(_entry(key).config)


def model_config(model_cfg: Mapping | DictConfig) -> Any:
    """Validate a model mapping against its key's dataclass; returns the typed dataclass instance.

    Raises ModelConfigError naming an unknown model (listing the available ones), an unknown key, a value
    of the wrong type, or a bad value.
    """
    cfg = model_cfg if isinstance(model_cfg, DictConfig) else OmegaConf.create(dict(model_cfg))
    key = cfg.get("name")
    if key is None:
        raise ModelConfigError(f"model config has no 'name'; available: {', '.join(MODELS)}")
    entry = _entry(key)
    try:
        merged = OmegaConf.merge(OmegaConf.structured(entry.config), cfg)
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        allowed = ", ".join(f.name for f in dataclasses.fields(entry.config))
        raise ModelConfigError(
            f"model {key!r}: {e.msg if hasattr(e, 'msg') else e} (allowed keys: {allowed})"
        ) from e


def min_window(model_cfg: Mapping | DictConfig) -> int:
    """The smallest window (samples) the configured model accepts."""
    cfg = model_config(model_cfg)
    return _entry(cfg.name).min_window(cfg)


def build_model(
    model_cfg: Mapping | DictConfig, window: int, in_channels: int = 3, out_channels: int = 1
) -> nn.Module:
    """Build the model named by `model_cfg["name"]` for windows of `window` samples.

    The module maps (B, in_channels, window) to (B, out_channels, window) when its `.output_mode` is
    "seq2seq", to (B, out_channels) (the target at index window // 2) when "middle". It carries `.key`.
    Raises WindowTooSmallError (naming model, window and minimum) when `window` is too short.
    """
    cfg = model_config(model_cfg)
    entry = _entry(cfg.name)
    smallest = entry.min_window(cfg)
    if window < smallest:
        raise WindowTooSmallError(
            f"model {cfg.name!r} needs a window of at least {smallest} samples, got window={window}"
        )
    model = entry.build(cfg, window, in_channels, out_channels)
    model.key = cfg.name
    return model

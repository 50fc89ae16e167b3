"""The model registry: the one place that maps a model key to its config, family, label and builder.

`build_model(model_cfg, window, in_channels, out_channels)` builds any of the 14 models (docs/reference.md §5)
from a mapping such as `conf/model/<key>.yaml`: `name: <key>` plus that model's hyperparameters. The YAML
files are the one source of the defaults (each variant lists only what it changes from its family's
shallow model); a dataclass per family types them, so a misspelt key or a wrong type fails here, naming
the key, and keys a mapping leaves out come from the model's file.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from torch import nn

from motorsweep import paths

from .cnn import ConvNet, min_conv_window
from .encdec import RECURRENCES, SKIPS, EncoderDecoder
from .feedforward import FeedForward
from .recurrent import RecurrentNet


class ModelConfigError(ValueError):
    """A model config names an unknown model, has an unknown key, a wrong type or a bad value."""


class WindowTooSmallError(ModelConfigError):
    """The window is shorter than the smallest one the model accepts."""


def _check_lengths(cfg: Any, *names: str) -> None:
    sizes = {n: len(getattr(cfg, n)) for n in names}
    if len(set(sizes.values())) != 1 or 0 in sizes.values():
        raise ModelConfigError(
            f"{cfg.name}: {', '.join(names)} must be non-empty and of equal length, got {sizes}"
        )


# ---- one typed config per family; the values are in conf/model/<key>.yaml -------------------------------


@dataclass
class FFNNConfig:
    name: str
    hidden: list[int]  # units per hidden layer
    dropout: float
    dropout_after: list[int]  # 0-based hidden layers followed by dropout


@dataclass
class RNNConfig:
    name: str
    hidden_size: int
    num_layers: int
    nonlinearity: str  # nn.RNN's: relu or tanh
    head: list[int]  # per-step hidden layers after the recurrence
    dropout: float  # between stacked recurrent layers

    def __post_init__(self):
        if self.nonlinearity not in ("relu", "tanh"):
            raise ModelConfigError(
                f"{self.name}: nonlinearity must be relu or tanh, got {self.nonlinearity!r}"
            )


@dataclass
class LSTMConfig:
    name: str
    hidden_size: int
    num_layers: int
    head: list[int]
    dropout: float


@dataclass
class CNNConfig:
    name: str
    channels: list[int]
    kernels: list[int]
    strides: list[int]
    head: list[int]  # hidden layers after the flatten
    dropout: float  # after each head layer

    def __post_init__(self):
        _check_lengths(self, "channels", "kernels", "strides")


@dataclass
class EncDecConfig:
    name: str
    channels: list[int]  # encoder; the decoder mirrors it
    kernels: list[int]
    strides: list[int]
    skip: str  # none | plain | recurrent
    recurrence: str  # with skip=recurrent: rnn (nn.RNN, tanh) | diag (diagonal, bidirectional)
    bidirectional: bool
    diag_shared: bool  # diag: one (w, u, b) for both directions (the published count)
    diag_u_std: float  # diag: u ~ N(0, diag_u_std^2) at init
    diag_impl: str  # diag: fast | reference (step by step, for tests and the bench)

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
    config: type  # the family's typed config
    build: Callable[[Any, int, int, int], nn.Module]
    min_window: Callable[[Any], int]


# family -> (typed config, builder, smallest window); a model's hyperparameters are in its YAML file
_FAMILIES = {
    "ffnn": (FFNNConfig, _ffnn, _any_window),
    "rnn": (RNNConfig, _rnn, _any_window),
    "lstm": (LSTMConfig, _lstm, _any_window),
    "cnn": (CNNConfig, _cnn, _conv_window),
    "encdec": (EncDecConfig, _encdec, _conv_window),
}
_MODELS = [  # (key, family, label), in the paper's order
    ("ffnn_shallow", "ffnn", "Shallow Feed-Forward"),
    ("ffnn_deep", "ffnn", "Deep Feed-Forward"),
    ("rnn_shallow", "rnn", "Shallow RNN"),
    ("rnn_deep", "rnn", "Deep RNN"),
    ("lstm_shallow", "lstm", "Shallow LSTM"),
    ("lstm_deep", "lstm", "Deep LSTM"),
    ("cnn_shallow", "cnn", "Shallow CNN"),
    ("cnn_deep", "cnn", "Deep CNN"),
    ("encdec_shallow", "encdec", "Shallow EncDec"),
    ("encdec_deep", "encdec", "Deep EncDec"),
    ("encdec_skip", "encdec", "Skip"),
    ("encdec_rnn_skip", "encdec", "RNN-Skip"),
    ("encdec_birnn_skip", "encdec", "BiRNN-Skip"),
    ("encdec_diag_birnn_skip", "encdec", "DiagBiRNN-Skip"),
]
MODELS: dict[str, ModelEntry] = {
    key: ModelEntry(key, label, fam, *_FAMILIES[fam]) for key, fam, label in _MODELS
}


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
    """The defaults of model `key` as a DictConfig: what Hydra composes for `model=<key>`."""
    return OmegaConf.create(_defaults(_entry(key).key))


@functools.cache
def _defaults(key: str) -> dict:
    """conf/model/<key>.yaml over the file its defaults list names (`[<family's shallow model>, _self_]`,
    the one form the model files use), as a plain dict."""
    node = OmegaConf.to_container(OmegaConf.load(paths.CONF_DIR / "model" / f"{key}.yaml"))
    *bases, last = node.pop("defaults", ["_self_"])
    if last != "_self_" or any(not isinstance(b, str) or b == "_self_" for b in bases):
        raise ModelConfigError(f"conf/model/{key}.yaml: its defaults list must name base files, _self_ last")
    merged: dict = {}
    for base in bases:
        merged.update(_defaults(base))
    return {**merged, **node}


def model_config(model_cfg: Mapping | DictConfig) -> Any:
    """Validate a model mapping against its family's dataclass, the keys it leaves out taken from the
    model's defaults (`default_config`); returns the typed dataclass instance.

    Raises ModelConfigError naming an unknown model (listing the available ones), an unknown key, a value
    of the wrong type, or a bad value.
    """
    cfg = model_cfg if isinstance(model_cfg, DictConfig) else OmegaConf.create(dict(model_cfg))
    key = cfg.get("name")
    if key is None:
        raise ModelConfigError(f"model config has no 'name'; available: {', '.join(MODELS)}")
    entry = _entry(key)
    try:
        merged = OmegaConf.merge(OmegaConf.structured(entry.config), _defaults(key), cfg)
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

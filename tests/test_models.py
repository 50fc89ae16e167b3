"""The 14 models of docs/reference.md §5: published parameter counts, shapes over the paper's window sweep,
multi-output, config validation and the Table 1 description."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from motorsweep import paths
from motorsweep.models import (
    MODELS,
    ModelConfigError,
    WindowTooSmallError,
    build_model,
    default_config,
    describe,
    family,
    label,
    min_window,
    summarize,
)

# (window the count is published at, count for one output channel); docs/reference.md §5
PUBLISHED = {
    "ffnn_shallow": (25, 734_209),
    "ffnn_deep": (20, 751_617),
    "rnn_shallow": (100, 9_889),
    "rnn_deep": (100, 12_001),
    "lstm_shallow": (100, 13_441),
    "lstm_deep": (100, 21_889),
    "cnn_shallow": (100, 518_721),
    "cnn_deep": (100, 650_049),
    "encdec_shallow": (100, 309_185),
    "encdec_deep": (100, 1_096_385),
    "encdec_skip": (100, 364_801),
    "encdec_rnn_skip": (100, 638_145),
    "encdec_birnn_skip": (100, 967_105),
    "encdec_diag_birnn_skip": (100, 618_465),
}
SWEEP = (5, 10, 15, 20, 25, 30, 50, 100, 150, 200)
MIN_WINDOW = {"cnn_shallow": 52, "cnn_deep": 64, "encdec_deep": 24} | {
    k: 22 for k in MODELS if k.startswith("encdec") and k != "encdec_deep"
}


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_all_fourteen_keys_are_registered():
    assert set(MODELS) == set(PUBLISHED)


@pytest.mark.parametrize("key", PUBLISHED)
def test_parameter_count_is_the_published_one(key):
    window, count = PUBLISHED[key]
    assert n_params(build_model({"name": key}, window)) == count


@pytest.mark.parametrize("window", (5, 25, 150, 200))
def test_ffnn_counts_follow_the_window(window):
    assert n_params(build_model({"name": "ffnn_shallow"}, window)) == 3072 * window + 657_409
    assert n_params(build_model({"name": "ffnn_deep"}, window)) == 3072 * window + 690_177


def test_the_paper_prints_the_ffnn_counts_swapped():
    # §9: the paper's 751,617 (Shallow) is the Deep FFNN at W=20; its 1,118,209 (Deep) the Shallow at W=150
    assert n_params(build_model({"name": "ffnn_shallow"}, 150)) == 1_118_209


@pytest.mark.parametrize("key", [k for k in MODELS if family(k) in ("rnn", "lstm", "encdec")])
def test_sequence_model_counts_do_not_depend_on_the_window(key):
    assert n_params(build_model({"name": key}, 150)) == PUBLISHED[key][1]


def test_per_direction_diagonal_weights_double_the_diagonal_parameters():
    model = build_model({"name": "encdec_diag_birnn_skip", "diag_shared": False}, 100)
    assert n_params(model) == 618_465 + 3 * (32 + 64 + 128 + 256)


@pytest.mark.parametrize("key", PUBLISHED)
def test_min_window(key):
    assert min_window({"name": key}) == MIN_WINDOW.get(key, 1)


@pytest.mark.parametrize("key", PUBLISHED)
def test_every_window_of_the_sweep_gives_the_documented_shape_or_a_clear_error(key):
    smallest = min_window({"name": key})
    for window in SWEEP:
        if window < smallest:
            with pytest.raises(WindowTooSmallError, match=rf"'{key}'.*at least {smallest}.*window={window}"):
                build_model({"name": key}, window)
            continue
        model = build_model({"name": key}, window)
        out = model(torch.randn(2, 3, window))
        expected = (2, 1, window) if model.output_mode == "seq2seq" else (2, 1)
        assert out.shape == expected, (key, window)
        assert model.output_mode == ("middle" if family(key) in ("ffnn", "cnn") else "seq2seq")


@pytest.mark.parametrize("key", PUBLISHED)
def test_multi_output_and_gradients(key):
    model = build_model({"name": key}, 100, in_channels=3, out_channels=3)
    out = model(torch.randn(4, 3, 100))
    assert out.shape == ((4, 3, 100) if model.output_mode == "seq2seq" else (4, 3))
    out.square().mean().backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_dtype_follows_the_model_and_inputs():
    model = build_model({"name": "encdec_diag_birnn_skip"}, 30).double()
    assert model(torch.randn(2, 3, 30, dtype=torch.float64)).dtype == torch.float64


def test_seq2seq_models_accept_other_lengths_but_middle_models_say_what_they_were_built_for():
    assert build_model({"name": "encdec_skip"}, 100)(torch.randn(1, 3, 60)).shape == (1, 1, 60)
    with pytest.raises(ValueError, match="built for inputs"):
        build_model({"name": "cnn_shallow"}, 100)(torch.randn(1, 3, 60))


def test_strided_encdec_recovers_the_window():
    cfg = {"name": "encdec_shallow", "strides": [2, 1, 2, 1]}
    for window in (60, 61, 100, 101):
        assert build_model(cfg, window)(torch.randn(1, 3, window)).shape == (1, 1, window)


def test_cnn_flatten_follows_the_window():
    assert build_model({"name": "cnn_shallow"}, 200)(torch.randn(2, 3, 200)).shape == (2, 1)


# ---- configuration ---------------------------------------------------------------------------------------


def test_default_config_is_what_hydra_composes_from_the_model_files():
    from hydra import compose, initialize_config_dir

    from motorsweep import config

    config.register()
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        for key in PUBLISHED:
            composed = OmegaConf.to_container(compose("config", overrides=[f"model={key}"]).model)
            assert composed["name"] == key
            assert list(composed.items()) == list(OmegaConf.to_container(default_config(key)).items()), key


def test_families_and_labels():
    assert [family(k) for k in MODELS] == ["ffnn"] * 2 + ["rnn"] * 2 + ["lstm"] * 2 + ["cnn"] * 2 + [
        "encdec"
    ] * 6
    assert label("ffnn_shallow") == "Shallow Feed-Forward"
    assert label("encdec_diag_birnn_skip") == "DiagBiRNN-Skip"
    assert len({label(k) for k in MODELS}) == 14


@pytest.mark.parametrize(
    ("cfg", "pattern"),
    [
        ({"name": "cnn_shallow", "kernal": [3]}, "kernal"),  # a typo names the key
        ({"name": "rnn_shallow", "hidden_size": "big"}, "hidden_size"),  # wrong type names the key
        ({"name": "cnn_shallow", "kernels": ["a", 7, 5]}, r"kernels\[0\]"),
        ({"name": "transformer"}, "unknown model 'transformer'.*encdec_diag_birnn_skip"),
        ({"hidden": [1]}, "no 'name'.*ffnn_shallow"),
        ({"name": "encdec_skip", "skip": "dense"}, "skip must be one of"),
        ({"name": "cnn_deep", "kernels": [3, 3]}, "equal length"),
        ({"name": "rnn_deep", "nonlinearity": "gelu"}, "nonlinearity"),
        ({"name": "encdec_diag_birnn_skip", "bidirectional": False}, "bidirectional"),
    ],
)
def test_config_errors_are_clear(cfg, pattern):
    with pytest.raises(ModelConfigError, match=pattern):
        build_model(cfg, 100)


def test_overrides_and_dictconfig_inputs():
    cfg = OmegaConf.create({"name": "rnn_deep", "hidden_size": 16})
    model = build_model(cfg, 50)
    assert model.rnn.hidden_size == 16 and model.rnn.num_layers == 2 and model.key == "rnn_deep"


# ---- Table 1 -------------------------------------------------------------------------------------------


TABLE1 = {  # the paper's Table 1 architecture column
    "ffnn_shallow": "4 Linear",
    "ffnn_deep": "5 Linear",
    "rnn_shallow": "1 RNN → 2 Linear",
    "rnn_deep": "2 RNN → 2 Linear",
    "lstm_shallow": "1 LSTM → 2 Linear",
    "lstm_deep": "2 LSTM → 2 Linear",
    "cnn_shallow": "3 Conv → 2 Linear",
    "cnn_deep": "4 Conv → 2 Linear",
    "encdec_shallow": "4 Conv → 4 ConvTranspose",
    "encdec_deep": "5 Conv → 5 ConvTranspose",
    "encdec_rnn_skip": "4 Conv → 4 RNN → 4 ConvTranspose",
    "encdec_diag_birnn_skip": "4 Conv → 4 DiagBiRNN → 4 ConvTranspose",
}


@pytest.mark.parametrize("key", PUBLISHED)
def test_describe_rows_add_up_to_the_model(key):
    window = PUBLISHED[key][0]
    model = build_model({"name": key}, window)
    rows = describe(model)
    assert sum(r["params"] for r in rows) == n_params(model)
    assert rows[-1]["then"] == ""  # linear last layer
    assert all(r["then"].startswith("ReLU") for r in rows[:-1] if r["layer"] in ("Linear", "Conv"))
    assert rows[-1]["output"] == ("1" if model.output_mode == "middle" else f"1×{window}")
    summary = summarize(model)
    assert summary["params"] == PUBLISHED[key][1]
    if key in TABLE1:
        assert summary["architecture"] == TABLE1[key]
    assert summary["input"] == ("Flattened vector" if family(key) == "ffnn" else "Channelized")


def test_describe_shows_sizes_and_shapes():
    rows = describe(build_model({"name": "cnn_shallow"}, 100))
    assert rows[0]["size"] == "3→64, k=10, s=3" and rows[0]["output"] == "64×31"
    assert rows[3]["size"] == "2304→128"  # 256 channels × 9 steps at W=100
    rows = describe(build_model({"name": "ffnn_shallow"}, 25))
    assert rows[1]["then"] == "ReLU, Dropout(0.5)"

"""Speed paths keep results: freed-memory reuse, and every model's training step on the paths it takes."""

from __future__ import annotations

import contextlib
import sys

import pytest
import torch

from motorsweep.models import MODELS
from motorsweep.train.loop import reuse_freed_memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_reuse_freed_memory_stops_page_faults_of_repeated_large_buffers():
    import resource

    assert reuse_freed_memory()

    def churn() -> int:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(5):
            torch.empty(8 << 20).fill_(1.0)  # 32 MB, allocated, touched and freed: one training buffer
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

    churn()  # the first round grows the heap
    # without reuse every round maps and faults in 5 x 8,192 fresh pages (40,960, measured); with it a
    # round now and then still re-faults one buffer, so take the best of three
    assert min(churn() for _ in range(3)) < 8192


def channel_major_forward(model, x):
    """The encoder-decoder as plain 1-D modules on (B, C, L) tensors: the layout-free reference."""
    feats = []
    for layer in model.encoder:
        x = layer(x)
        feats.append(x)
    if model.skip == "recurrent":
        skips = [rnn(f) for rnn, f in zip(model.skips, feats, strict=True)]
    elif model.skip == "plain":
        skips = feats[:-1] + [None]
    else:
        skips = [None] * len(feats)
    y = feats[-1]
    for layer, s in zip(model.decoder, reversed(skips), strict=True):
        y = layer(y if s is None else torch.cat((y, s), dim=1))
    return y


ENCDECS = [
    "encdec_shallow",
    "encdec_deep",
    "encdec_skip",
    "encdec_rnn_skip",
    "encdec_birnn_skip",
    "encdec_diag_birnn_skip",
]


@pytest.mark.parametrize("key", ENCDECS)
@pytest.mark.parametrize("window", [29, 100, 200])
def test_channels_last_encdec_matches_the_channel_major_modules(key, window):
    from motorsweep.models import build_model, min_window

    window = max(window, min_window({"name": key}))
    torch.manual_seed(window)
    model = build_model({"name": key}, window, out_channels=3)
    x = torch.randn(4, 3, window)
    out = model(x)
    assert out.shape == (4, 3, window) and out.is_contiguous()
    # float32: the kernels sum in another order, round-off only (measured against the tensor's size)
    ref = channel_major_forward(model, x)
    assert (out - ref).norm() <= 1e-5 * ref.norm()
    # gradients in float64: in float32 a pre-activation within round-off of zero can take the other side
    # of a ReLU on the two paths (seen once in 157k at W = 100), which moves a gradient by far more than
    # round-off although both paths are right
    model.double()
    xd = x.double().requires_grad_()
    seed = torch.randn(4, 3, window, dtype=torch.float64)
    results = []
    for forward in (model.forward, lambda x: channel_major_forward(model, x)):
        model.zero_grad(set_to_none=True)
        xd.grad = None
        forward(xd).backward(seed)
        results.append([("dx", xd.grad.clone())] + [(n, p.grad.clone()) for n, p in model.named_parameters()])
    for (name, a), (ref_name, r) in zip(*results, strict=True):
        assert name == ref_name
        torch.testing.assert_close(a, r, rtol=1e-9, atol=1e-11, msg=name)


def test_channels_last_strided_encdec_matches_the_channel_major_modules():
    from motorsweep.models import build_model

    torch.manual_seed(0)
    model = build_model({"name": "encdec_skip", "strides": [2, 1, 2, 1]}, 100)
    x = torch.randn(2, 3, 100)
    torch.testing.assert_close(model(x), channel_major_forward(model, x), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("impl", ["numba", "torch"])
def test_diag_recurrence_gives_the_same_on_channels_last_inputs(impl):
    from motorsweep.models.diag_rnn import diag_birnn, diag_birnn_torch

    fn = diag_birnn if impl == "numba" else diag_birnn_torch
    g = torch.Generator().manual_seed(3)
    base = torch.randn(4, 16, 37, generator=g)
    w, u, b = (torch.randn(2, 16, generator=g).mul(0.5).requires_grad_() for _ in range(3))
    seed = torch.randn(4, 32, 37, generator=g)
    results = []
    channels_last = base.transpose(1, 2).contiguous().transpose(1, 2)
    for x in (base.clone(), channels_last):
        x.requires_grad_()
        out = fn(x, w, u, b)
        results.append((out, *torch.autograd.grad(out, (x, w, u, b), seed)))
    for name, a, r in zip(("h", "dx", "dw", "du", "db"), *results, strict=True):
        torch.testing.assert_close(a, r, rtol=0, atol=0, msg=name)
    assert results[1][1].stride(1) == 1  # dx comes back channels last, as x came in


def test_the_recurrence_kernels_leave_torchs_thread_count_alone():
    # numba's OpenMP pool, launched by the first kernel call, resets OpenMP's (and so torch's) thread
    # count to every core; a fresh process, since this one's pool may be running already
    import subprocess

    code = (
        "import torch; torch.set_num_threads(1)\n"
        "from motorsweep.models import diag_birnn\n"
        "x = torch.randn(2, 4, 9); p = torch.ones(4)\n"
        "diag_birnn(x, p, p * 0.1, p * 0)\n"
        "print(torch.get_num_threads())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"


@pytest.mark.parametrize("im2col", [False, True])
@pytest.mark.parametrize("key", ["cnn_shallow", "cnn_deep"])
def test_channels_last_cnn_matches_the_channel_major_modules(key, im2col, monkeypatch):
    """On either path the CNNs' channels-last convolutions take (oneDNN's, or im2col + GEMM, which a CPU
    with AVX2 at most takes), against the plain channel-major modules, float64, every layer's dx too."""
    from motorsweep.models import build_model, nhwc

    monkeypatch.setattr(nhwc, "im2col_convs_pay", lambda: im2col)
    taken = []
    real = nhwc._Im2colConv.apply
    monkeypatch.setattr(nhwc._Im2colConv, "apply", lambda *a: taken.append(1) or real(*a))
    torch.manual_seed(1)
    model = build_model({"name": key}, 100, out_channels=3).double()

    def channel_major(x):
        for layer in model.convs:
            x = layer(x)
        return model.head(x)

    results = []
    x = torch.randn(4, 3, 100, dtype=torch.float64, requires_grad=True)
    for forward in (model.forward, channel_major):
        model.zero_grad(set_to_none=True)
        x.grad = None
        out = forward(x)
        out.backward(torch.ones_like(out))
        results.append([out.detach(), x.grad.clone()] + [p.grad.clone() for p in model.parameters()])
    for a, r in zip(*results, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-9, atol=1e-11)
    assert len(taken) == (len(model.convs) if im2col else 0)


@pytest.mark.parametrize("weights_gemm", [False, True])
@pytest.mark.parametrize("cfg", [{"name": "encdec_deep"}, {"name": "encdec_skip", "strides": [2, 1, 2, 1]}])
def test_encoder_weight_gradients_as_one_gemm_match_the_channel_major_modules(cfg, weights_gemm, monkeypatch):
    """The encoders' convolutions with the weight gradient as one GEMM (which a CPU with AVX2 at most
    takes) or all oneDNN's, against the plain channel-major modules in float64: output, dx, every
    parameter's gradient; strided layers too."""
    from motorsweep.models import build_model, nhwc

    monkeypatch.setattr(nhwc, "im2col_convs_pay", lambda: weights_gemm)
    taken = []
    real = nhwc._ConvGemmWeightGrad.apply
    monkeypatch.setattr(nhwc._ConvGemmWeightGrad, "apply", lambda *a: taken.append(1) or real(*a))
    torch.manual_seed(3)
    model = build_model(cfg, 100, out_channels=3).double()
    x = torch.randn(3, 3, 100, dtype=torch.float64, requires_grad=True)
    seed = torch.randn(3, 3, 100, dtype=torch.float64)
    results = []
    for forward in (model.forward, lambda x: channel_major_forward(model, x)):
        model.zero_grad(set_to_none=True)
        x.grad = None
        out = forward(x)
        out.backward(seed)
        results.append([("out", out.detach()), ("dx", x.grad.clone())]
                       + [(n, p.grad.clone()) for n, p in model.named_parameters()])
    for (name, a), (_, r) in zip(*results, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-9, atol=1e-11, msg=name)
    wide = sum(layer[0].in_channels >= 32 for layer in model.encoder)  # the 3-channel input layer: oneDNN's
    assert len(taken) == (wide if weights_gemm else 0) and wide == len(model.encoder) - 1


@pytest.mark.parametrize("key", ["cnn_deep", "encdec_deep"])
def test_the_gemm_convolutions_train_float32_as_onednns(key, monkeypatch):
    """A float32 training step, batch 64: the same loss and gradients with the GEMM paths as with
    oneDNN's kernels alone, the gradients contiguous."""
    from motorsweep.models import build_model, nhwc

    torch.manual_seed(2)
    model = build_model({"name": key}, 100, out_channels=1)
    x = torch.randn(64, 3, 100)
    grads = []
    for im2col in (False, True):
        monkeypatch.setattr(nhwc, "im2col_convs_pay", lambda flag=im2col: flag)
        model.zero_grad(set_to_none=True)
        model(x).square().mean().backward()
        grads.append([p.grad.clone() for p in model.parameters()])
        assert all(p.grad.is_contiguous() for p in model.parameters())
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("bidirectional", [False, True])
@pytest.mark.parametrize("length", [1, 2, 23])
@pytest.mark.parametrize(("nonlinearity", "layers"), [("tanh", 1), ("relu", 1), ("relu", 2), ("tanh", 2)])
def test_cpu_elman_rnn_matches_nn_rnn(nonlinearity, layers, bidirectional, length, dtype):
    # float32 tanh takes the vectorised kernel (a few ulps from torch's), float64 torch's own
    from motorsweep.models import elman

    torch.manual_seed(length)
    rnn = torch.nn.RNN(12, 12, layers, nonlinearity, batch_first=True, bidirectional=bidirectional).to(dtype)
    x = torch.randn(5, length, 12, dtype=dtype, requires_grad=True)
    assert elman.supported(rnn, x)
    seed = torch.randn(5, length, 24 if bidirectional else 12, dtype=dtype)
    tol = dict(rtol=1e-10, atol=1e-12) if dtype == torch.float64 else dict(rtol=1e-5, atol=2e-6)
    results = []
    for forward in (lambda: rnn(x)[0], lambda: elman.batch_major(rnn, x), lambda: elman.time_major(rnn, x)):
        rnn.zero_grad(set_to_none=True)
        x.grad = None
        out = forward()
        out.backward(seed)
        results.append([out.detach(), x.grad.clone()] + [p.grad.clone() for p in rnn.parameters()])
    plain, batch_major, time_major = results
    assert batch_major[0].is_contiguous()
    if length > 1:  # time-major memory under the batch-first view, as nn.RNN's CPU output
        assert time_major[0].stride() == plain[0].stride() == (seed.shape[2], 5 * seed.shape[2], 1)
    for fast in (batch_major, time_major):
        for a, r in zip(plain, fast, strict=True):
            torch.testing.assert_close(a, r, **tol)


def test_elman_keeps_nn_rnn_where_it_does_not_apply():
    from motorsweep.models import elman

    x = torch.randn(2, 5, 4)
    assert not elman.supported(torch.nn.RNN(4, 4, 2, batch_first=True, dropout=0.5), x)  # training
    assert elman.supported(torch.nn.RNN(4, 4, 2, batch_first=True, dropout=0.5).eval(), x)
    assert not elman.supported(torch.nn.RNN(4, 4, batch_first=True, bias=False), x)
    assert not elman.supported(torch.nn.RNN(4, 4), x)  # time-major input
    assert not elman.supported(torch.nn.LSTM(4, 4, batch_first=True), x)
    with elman.plain():
        assert not elman.supported(torch.nn.RNN(4, 4, batch_first=True), x)


@pytest.mark.parametrize("key", ["rnn_shallow", "rnn_deep", "lstm_shallow", "lstm_deep"])
def test_recurrent_models_give_the_same_through_pytorchs_modules_as_through_their_cpu_paths(key, monkeypatch):
    # the benchmarks' ReLU RNNs take `elman` and their LSTMs `lstm` on CPUs where it pays; nn.RNN and
    # nn.LSTM elsewhere and on CUDA (and nn.LSTM in inference)
    from motorsweep.models import build_model, elman, lstm, recurrent

    path = elman if key.startswith("rnn") else lstm
    torch.manual_seed(0)
    model = build_model({"name": key}, 31, out_channels=3).double()
    x = torch.randn(4, 3, 31, dtype=torch.float64)
    calls = []
    monkeypatch.setattr(path, "time_major", lambda *a, f=path.time_major: calls.append(1) or f(*a))
    results = []
    for fast in (True, False):
        monkeypatch.setattr(recurrent, "small_rnns_pay", lambda fast=fast: fast)
        model.zero_grad(set_to_none=True)
        out = model(x)
        out.square().sum().backward()
        results.append([out.detach()] + [p.grad.clone() for p in model.parameters()])
    assert len(calls) == 1
    for a, r in zip(*results, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("bidirectional", [False, True])
@pytest.mark.parametrize("length", [1, 2, 23])
@pytest.mark.parametrize("layers", [1, 2])
def test_cpu_lstm_matches_nn_lstm(layers, bidirectional, length, dtype):
    # float32 takes the vectorised tanh (a few ulps from torch's), float64 math.tanh
    from motorsweep.models import lstm

    torch.manual_seed(length)
    net = torch.nn.LSTM(3, 12, layers, batch_first=True, bidirectional=bidirectional).to(dtype)
    x = torch.randn(5, length, 3, dtype=dtype, requires_grad=True)
    assert lstm.supported(net, x)
    seed = torch.randn(5, length, 24 if bidirectional else 12, dtype=dtype)
    tol = dict(rtol=1e-10, atol=1e-12) if dtype == torch.float64 else dict(rtol=1e-5, atol=2e-6)
    results = []
    for forward in (lambda: net(x)[0], lambda: lstm.time_major(net, x)):
        net.zero_grad(set_to_none=True)
        x.grad = None
        out = forward()
        out.backward(seed)
        results.append([out.detach(), x.grad.clone()] + [p.grad.clone() for p in net.parameters()])
    plain, fast = results
    if length > 1:  # time-major memory under the batch-first view, as nn.LSTM's CPU output
        assert fast[0].stride() == plain[0].stride() == (seed.shape[2], 5 * seed.shape[2], 1)
    for a, r in zip(plain, fast, strict=True):
        torch.testing.assert_close(a, r, **tol)


def test_cpu_lstm_passes_gradcheck_and_repeats_its_bits():
    from motorsweep.models import lstm

    torch.manual_seed(0)
    net = torch.nn.LSTM(3, 4, 2, batch_first=True, bidirectional=True).double()
    x = torch.randn(3, 6, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, *p: lstm.time_major(net, x), (x, *net.parameters()))
    net = torch.nn.LSTM(3, 32, batch_first=True)
    x = torch.randn(64, 50, 3)
    runs = []
    for _ in range(2):
        net.zero_grad(set_to_none=True)
        out = lstm.time_major(net, x)
        out.square().sum().backward()
        runs.append([out.detach()] + [p.grad.clone() for p in net.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*runs, strict=True))


def test_lstm_keeps_nn_lstm_where_it_does_not_apply():
    from motorsweep.models import lstm

    x = torch.randn(2, 5, 4)
    assert not lstm.supported(torch.nn.LSTM(4, 4, 2, batch_first=True, dropout=0.5), x)  # training
    assert lstm.supported(torch.nn.LSTM(4, 4, 2, batch_first=True, dropout=0.5).eval(), x)
    assert not lstm.supported(torch.nn.LSTM(4, 4, batch_first=True, bias=False), x)
    assert not lstm.supported(torch.nn.LSTM(4, 4, batch_first=True, proj_size=2), x)
    assert not lstm.supported(torch.nn.LSTM(4, 4), x)  # time-major input
    assert not lstm.supported(torch.nn.RNN(4, 4, batch_first=True), x)
    assert not lstm.supported(torch.nn.LSTM(4, 4, batch_first=True), x.half())
    with torch.no_grad():  # inference: nn.LSTM's own path is as fast
        assert not lstm.supported(torch.nn.LSTM(4, 4, batch_first=True), x)
    with lstm.plain():
        assert not lstm.supported(torch.nn.LSTM(4, 4, batch_first=True), x)


def test_the_vectorised_float32_tanh_is_within_a_few_ulps_of_float64s():
    from motorsweep.models.diag_kernels import tanh32_

    tiny = torch.logspace(-30, 0, 2001)
    x = torch.cat([torch.linspace(-12, 12, 200_002), tiny, -tiny, torch.tensor([0.0, -0.0])]).reshape(-1, 6)
    out = x.clone()
    tanh32_(out.numpy())
    ref = torch.tanh(x.double())
    err = (out.double() - ref).abs()
    assert err.max() < 4e-7 and (err / ref.abs().clamp_min(1e-38)).max() < 4e-7  # tiny arguments too
    assert torch.equal(out[x == 0], x[x == 0]) and out.abs().max() <= 1


def test_rnn_skip_gives_the_same_through_nn_rnn_as_on_cpus_fast_path(monkeypatch):
    # the nn.RNN path is what CUDA runs; on CPU it is only reached by switching the fast one off
    from motorsweep.models import build_model, elman

    torch.manual_seed(0)
    model = build_model({"name": "encdec_birnn_skip"}, 40, out_channels=3).double()
    x = torch.randn(3, 3, 40, dtype=torch.float64)
    results = []
    for fast in (True, False):
        monkeypatch.setattr(elman, "supported", lambda rnn, x, fast=fast: fast)
        model.zero_grad(set_to_none=True)
        out = model(x)
        out.square().sum().backward()
        results.append([out.detach()] + [p.grad.clone() for p in model.parameters()])
    for a, r in zip(*results, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("p", [0.5, 0.2, 0.75])
@pytest.mark.parametrize("numba_mask", [True, False], ids=["numba-mask", "torch-fallback"])
def test_cpu_dropout_draws_nn_dropouts_mask_and_leaves_the_generator_as_it(dtype, p, numba_mask, monkeypatch):
    from motorsweep import mt19937
    from motorsweep.models.feedforward import Dropout

    if numba_mask:
        assert mt19937.mask((2,), 0.5, dtype) is not None  # this build's generator passes the check
    else:
        monkeypatch.setattr(mt19937, "_checked", False)

    x = torch.randn(64, 300, dtype=dtype, requires_grad=True)
    seed = torch.randn(64, 300, dtype=dtype)
    results = []
    for module in (torch.nn.Dropout(p), Dropout(p)):
        torch.manual_seed(11)
        x.grad = None
        out = module(x)
        out.backward(seed)
        results.append([out.detach(), x.grad.clone(), torch.rand(4)])  # the last: the generator after
    for a, r in zip(*results, strict=True):
        assert torch.equal(a, r)
    assert results[0][0].eq(0).any() and results[0][0].ne(0).any()
    assert torch.equal(Dropout(p).eval()(x), x)


@pytest.mark.parametrize("skip", [0, 1, 2, 311, 623, 624, 625, 1249])
@pytest.mark.parametrize("shape", [(256, 512), (3, 311), (1,), (0, 4)])
def test_the_numba_dropout_mask_is_bernoullis_from_any_point_of_the_stream(skip, shape):
    """Every position of the Mersenne Twister's 624-word block (odd ones split each draw's two words
    across blocks), small and block-spanning masks: bernoulli_'s mask and generator state."""
    from motorsweep import mt19937

    runs = []
    for ours in (True, False):
        torch.manual_seed(5)
        torch.empty(skip).uniform_()  # float32: one word per element, so any offset in the block
        if ours:
            noise = mt19937.mask(shape, 0.7, torch.float32)
        else:
            noise = torch.empty(shape, dtype=torch.float64).bernoulli_(0.7).float().div_(0.7)
        runs.append((noise, torch.default_generator.get_state(), torch.rand(3)))
    for a, r in zip(*runs, strict=True):
        assert torch.equal(a, r)


def test_the_numba_dropout_mask_falls_back_where_the_generator_is_not_the_one_it_reads(monkeypatch):
    from motorsweep import mt19937

    monkeypatch.setattr(mt19937, "_checked", None)
    monkeypatch.setattr(mt19937, "_STATE_BYTES", 5057)  # another build's state layout
    assert mt19937.mask((4, 4), 0.5, torch.float32) is None
    assert mt19937.mask((4, 4), 0.5, torch.bfloat16) is None  # a dtype it does not write


@pytest.mark.parametrize(
    ("n", "k"), [(2, 1), (7, 6), (1000, 1), (1000, 999), (70_001, 4096), (1_500_000, 128)]
)
@pytest.mark.parametrize("skip", [0, 1, 623, 624, 2000])
def test_randperms_head_is_torchs_from_any_point_of_the_stream(n, k, skip):
    # the epoch's window subset: the same indices, and the generator left where torch.randperm leaves it
    from motorsweep import mt19937

    ours, ref = torch.Generator().manual_seed(n + skip), torch.Generator().manual_seed(n + skip)
    for g in (ours, ref):
        torch.empty(skip, dtype=torch.float32).random_(generator=g)  # to another point of the stream
    for _ in range(2):  # twice: the second from where the first left the stream
        got = mt19937.randperm_head(n, k, ours)
        assert got.dtype == torch.int64 and torch.equal(got, torch.randperm(n, generator=ref)[:k])
        assert torch.equal(ours.get_state(), ref.get_state())
    assert mt19937._perm_checked


def test_randperms_head_falls_back_where_it_does_not_apply(monkeypatch):
    from motorsweep import mt19937

    g, ref = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    for n, k in ((5, 5), (5, 9)):  # all of the permutation (or more): torch's own
        assert torch.equal(mt19937.randperm_head(n, k, g), torch.randperm(n, generator=ref)[:k])
    monkeypatch.setattr(mt19937, "_perm_checked", None)
    monkeypatch.setattr(mt19937, "_STATE_BYTES", 5057)  # another build's state layout
    assert torch.equal(mt19937.randperm_head(100, 3, g), torch.randperm(100, generator=ref)[:3])
    assert mt19937._perm_checked is False
    assert torch.equal(g.get_state(), ref.get_state())


def test_ffnn_trains_the_same_with_either_dropout():
    from motorsweep.models import build_model
    from motorsweep.models.feedforward import Dropout

    runs = []
    for plain in (False, True):
        torch.manual_seed(2)
        model = build_model({"name": "ffnn_shallow"}, 20, out_channels=3)
        assert any(isinstance(m, Dropout) for m in model.net)
        if plain:
            model.net = torch.nn.Sequential(
                *(torch.nn.Dropout(m.p) if isinstance(m, Dropout) else m for m in model.net))
        opt = torch.optim.SGD(model.parameters(), lr=0.1)
        for _ in range(3):
            opt.zero_grad()
            model(torch.randn(32, 3, 20)).square().mean().backward()
            opt.step()
        runs.append([p.detach().clone() for p in model.parameters()])
    for a, r in zip(*runs, strict=True):
        assert torch.equal(a, r)


def test_flatten_gives_its_gradient_in_the_inputs_layout():
    from motorsweep.models.nhwc import Flatten

    base = torch.randn(4, 6, 1, 5, dtype=torch.float64).contiguous(memory_format=torch.channels_last)
    x = base.squeeze(2).requires_grad_()  # (B, C, L) with C innermost, as the ConvNet's last map
    seed = torch.randn(4, 30, dtype=torch.float64)
    out = Flatten()(x)
    assert torch.equal(out, x.detach().reshape(4, 30))  # channel-major order, as nn.Flatten
    out.backward(seed)
    assert x.grad.stride() == x.stride()
    assert torch.equal(x.grad, seed.view(4, 6, 5))


@pytest.mark.parametrize("key", ["rnn_shallow", "lstm_deep"])
@pytest.mark.parametrize("out_channels", [1, 3])
def test_step_heads_fused_backward_matches_autograds(key, out_channels):
    from motorsweep.models import build_model, step_head

    torch.manual_seed(out_channels)
    model = build_model({"name": key}, 23, out_channels=out_channels).double()
    x = torch.randn(5, 3, 23, dtype=torch.float64, requires_grad=True)
    seed = torch.randn(5, out_channels, 23, dtype=torch.float64)
    results = []
    probe = torch.zeros(1, 1, 32, dtype=torch.float64, requires_grad=True)
    for fast in (True, False):
        with contextlib.nullcontext() if fast else step_head.unfused():
            assert step_head.fused(model.head, probe) == fast
            model.zero_grad(set_to_none=True)
            x.grad = None
            out = model(x)
            out.backward(seed)
        results.append([out.detach(), x.grad.clone()] + [p.grad.clone() for p in model.parameters()])
    for a, r in zip(*results, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("onednn", ["conv+conv-backward", "conv", "none"])
@pytest.mark.parametrize("layout", ["time-major", "batch-major"])
def test_step_heads_float32_path_matches_the_plain_modules(layout, onednn, monkeypatch):
    """float32 runs the first Linear and its ReLU as oneDNN's fused 1x1 convolution over the rows where
    they lie (the RNN's time-major output, or a contiguous one), and its backward as that convolution's
    where it pays, or as F.linear and GEMMs where a build lacks it: the same function to float32
    round-off, forward and gradients, with the output and the input gradient in the layouts the model
    hands on."""
    from motorsweep.models import step_head

    if onednn != "none" and not step_head._CONV_RELU:
        pytest.skip("this torch build has no oneDNN fused convolution")
    if onednn == "none":
        monkeypatch.setattr(step_head, "_CONV_RELU", None)
    asked = []
    conv_backward = onednn == "conv+conv-backward"
    monkeypatch.setattr(step_head, "conv_backward_pays", lambda: asked.append(1) or conv_backward)

    torch.manual_seed(0)
    head = torch.nn.Sequential(torch.nn.Linear(32, 256), torch.nn.ReLU(inplace=True), torch.nn.Linear(256, 3))
    base = torch.randn(23, 5, 32) if layout == "time-major" else torch.randn(5, 23, 32)
    seed = torch.randn(5, 23, 3)
    results = []
    for fast in (True, False):
        h = base.clone().requires_grad_()
        view = h.transpose(0, 1) if layout == "time-major" else h  # (5, 23, 32) either way
        with contextlib.nullcontext() if fast else step_head.unfused():
            assert step_head.fused(head, view) == fast
            head.zero_grad(set_to_none=True)
            out = step_head.step_head(head, view)
            out.backward(seed)
        assert out.shape == (5, 23, 3)
        results.append([out.detach(), h.grad.clone()] + [p.grad.clone() for p in head.parameters()])
    assert asked == ([1] if onednn != "none" else [])  # the fast backward asked, on the oneDNN path only
    for a, r in zip(*results, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-5, atol=1e-5)


def test_step_head_keeps_the_plain_path_where_it_does_not_apply():
    from motorsweep.models import step_head

    h = torch.randn(2, 7, 32, requires_grad=True)
    two = torch.nn.Sequential(torch.nn.Linear(32, 16), torch.nn.ReLU(), torch.nn.Linear(16, 8),
                              torch.nn.ReLU(), torch.nn.Linear(8, 1))
    one = torch.nn.Sequential(torch.nn.Linear(32, 16), torch.nn.ReLU(inplace=True), torch.nn.Linear(16, 1))
    assert not step_head.fused(two, h)
    assert step_head.fused(one, h)
    with torch.no_grad():
        assert not step_head.fused(one, h)
        # without autograd (validation) the forward still reads the RNN's time-major rows in place
        rows = torch.randn(7, 2, 32).transpose(0, 1)
        torch.testing.assert_close(step_head.step_head(one, rows), one(rows))
    torch.testing.assert_close(step_head.step_head(one, h), one(h))


@pytest.mark.parametrize("key", MODELS)
def test_cpu_fast_paths_run_under_autocast(key):
    """Under CPU bf16 autocast (the user's choice; training itself stays float32 on CPU) the fast paths
    step aside or widen their input, so every model trains and lands near its float32 result."""
    from motorsweep.models import build_model, min_window

    window = max(40, min_window({"name": key}))
    torch.manual_seed(0)
    model = build_model({"name": key}, window).eval()  # eval: no dropout draws to tell the runs apart
    x = torch.randn(4, 3, window)
    ref = model(x)
    ref.square().mean().backward()
    ref_grad = torch.cat([p.grad.flatten() for p in model.parameters()])
    model.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(x)
    out.float().square().mean().backward()
    grad = torch.cat([p.grad.flatten() for p in model.parameters()]).float()
    assert (out.float() - ref).norm() <= 0.05 * ref.norm()
    assert torch.isfinite(grad).all()
    assert torch.nn.functional.cosine_similarity(grad, ref_grad, dim=0) > 0.95


@pytest.mark.parametrize("key", ["ffnn_shallow", "cnn_shallow", "encdec_diag_birnn_skip"])
def test_cpu_bf16_training_repeats_bit_for_bit(key):
    """trainer.cpu_amp: the same seed gives the same weights under CPU bf16 autocast, as in float32."""
    from motorsweep.models import build_model, min_window
    from motorsweep.models.isa import cpu_bf16_native

    if not cpu_bf16_native():
        pytest.skip("this CPU has no bf16 in hardware")
    window = max(30, min_window({"name": key}))
    runs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = build_model({"name": key}, window)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        for _ in range(3):
            opt.zero_grad()
            with torch.autocast("cpu", dtype=torch.bfloat16):
                loss = model(torch.randn(16, 3, window)).float().square().mean()
            loss.backward()
            opt.step()
        runs.append([p.detach().clone() for p in model.parameters()])
    for a, b in zip(*runs, strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_fused_optimiser_trains_as_the_per_op_one(optimizer, dtype):
    """make_optimizer's fused kernel against the same optimiser run op by op: the same weights after a
    few steps (weight decay and momentum on), to round-off."""
    from motorsweep.config import TrainerConfig
    from motorsweep.models import build_model
    from motorsweep.train.loop import make_optimizer

    cfg = TrainerConfig(optimizer=optimizer, lr=1e-2, weight_decay=1e-3, momentum=0.9)
    runs = []
    for fused in (True, False):
        torch.manual_seed(3)
        model = build_model({"name": "ffnn_shallow"}, 20).to(dtype)
        opt = make_optimizer(model, cfg)
        assert opt.defaults["fused"] is True
        if not fused:
            opt = type(opt)(model.parameters(), **{**opt.defaults, "fused": None})
        for step in range(5):
            torch.manual_seed(step)
            opt.zero_grad()
            model(torch.randn(16, 3, 20, dtype=dtype)).square().mean().backward()
            opt.step()
        runs.append([p.detach().clone() for p in model.parameters()])
    # float32: where Adam's second moment is tiny its step (lr * m / sqrt(v)) carries the round-off of both
    tol = {"rtol": 1e-4, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-14}
    for a, r in zip(*runs, strict=True):
        torch.testing.assert_close(a, r, **tol)

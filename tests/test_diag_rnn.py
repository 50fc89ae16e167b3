"""The fast diagonal BiRNN against the plain step-by-step reference: forward and every gradient."""

from __future__ import annotations

import math

import pytest
import torch

from motorsweep.models import DiagBiRNN, build_model, diag_birnn, diag_birnn_reference
from motorsweep.models.diag_rnn import diag_birnn_torch

FAST = {"numba": diag_birnn, "torch": diag_birnn_torch}  # on CPU diag_birnn is the numba kernel

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


def params(shape, dtype=torch.float64, device="cpu", scale=0.5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [
        (torch.randn(shape, generator=g, dtype=dtype) * scale).to(device).requires_grad_() for _ in range(3)
    ]


@pytest.mark.parametrize("impl", FAST)
@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("length", [1, 2, 7])
def test_gradcheck_float64(impl, shared, length):
    x = torch.randn(2, 3, length, dtype=torch.float64, requires_grad=True)
    w, u, b = params((3,) if shared else (2, 3))
    assert torch.autograd.gradcheck(FAST[impl], (x, w, u, b))


def grads(fn, x, w, u, b, seed=1):
    out = fn(x, w, u, b)
    g = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed), dtype=out.dtype).to(out.device)
    return (out, *torch.autograd.grad(out, (x, w, u, b), g))


@pytest.mark.parametrize("impl", FAST)
@pytest.mark.parametrize("shared", [True, False])
def test_matches_reference_float32_at_realistic_size(impl, shared):
    channels, length = 64, 91
    x = torch.randn(16, channels, length, requires_grad=True)
    w, u, b = params((channels,) if shared else (2, channels), dtype=torch.float32, scale=0.3)
    fast, ref = grads(FAST[impl], x, w, u, b), grads(diag_birnn_reference, x, w, u, b)
    for name, a, r in zip(("h", "dx", "dw", "du", "db"), fast, ref, strict=True):
        assert a.shape == r.shape, name
        # reductions over 16 x 91 terms differ in summation order only
        torch.testing.assert_close(a, r, rtol=1e-4, atol=1e-4, msg=name)


@pytest.mark.parametrize("length", [5, 10, 25, 50, 100, 150, 200])
def test_numba_float32_is_as_exact_as_the_reference(length):
    # both float32 paths against the float64 truth: the numba kernel (rational tanh, its own summation
    # order) may not be further from it than the step-by-step float32 reference is, plus a little.
    # Inputs of scale 3 push tanh into saturation, where the rational tanh is least exact.
    g = torch.Generator().manual_seed(length)
    x = torch.randn(8, 32, length, generator=g, dtype=torch.float64) * 3
    w, u, b = params((2, 32), scale=0.5, seed=length)
    seed = torch.randn(8, 64, length, generator=g, dtype=torch.float64)

    def run(fn, dtype):
        xs, ps = x.to(dtype).requires_grad_(), [p.detach().to(dtype).requires_grad_() for p in (w, u, b)]
        out = fn(xs, *ps)
        return [t.double() for t in (out, *torch.autograd.grad(out, (xs, *ps), seed.to(dtype)))]

    truth = run(diag_birnn_reference, torch.float64)
    fast, ref = run(diag_birnn, torch.float32), run(diag_birnn_reference, torch.float32)
    for name, f, r, t in zip(("h", "dx", "dw", "du", "db"), fast, ref, truth, strict=True):
        scale = max(1.0, t.abs().max().item())
        err_fast, err_ref = (f - t).abs().max().item(), (r - t).abs().max().item()
        assert err_fast <= 2 * err_ref + 2e-6 * scale, (
            f"{name} at L={length}: {err_fast:.3g} vs {err_ref:.3g}"
        )


def test_numba_uses_and_restores_thread_counts():
    # the kernel follows torch's thread count, and one or two threads give the same bits
    x = torch.randn(16, 32, 60, requires_grad=True)
    w, u, b = params((32,), dtype=torch.float32)
    n = torch.get_num_threads()
    results = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            results.append(grads(diag_birnn, x, w, u, b))
    finally:
        torch.set_num_threads(n)
    for a, r in zip(*results, strict=True):
        assert torch.equal(a, r)


def test_numba_tanh_accuracy():
    import numba
    import numpy as np

    from motorsweep.models.diag_kernels import tanh32

    v = np.linspace(-12, 12, 200_001, dtype=np.float32)
    approx = numba.njit(lambda a: np.array([tanh32(e) for e in a], dtype=np.float32))(v)
    assert approx.dtype == np.float32
    err = np.abs(approx.astype(np.float64) - np.tanh(v.astype(np.float64)))
    assert err.max() < 5e-7
    assert np.all(np.abs(approx) <= 1)


def test_recurrence_by_hand():
    # one channel, w = 1, u = 0.5, b = 0: forward h = tanh(x_t + 0.5 h_{t-1}), backward from the end
    x = torch.tensor([[[1.0, -2.0, 0.5]]])
    w, u, b = torch.ones(1), torch.full((1,), 0.5), torch.zeros(1)
    f0 = torch.tanh(torch.tensor(1.0))
    f1 = torch.tanh(-2.0 + 0.5 * f0)
    f2 = torch.tanh(0.5 + 0.5 * f1)
    b2 = torch.tanh(torch.tensor(0.5))
    b1 = torch.tanh(-2.0 + 0.5 * b2)
    b0 = torch.tanh(1.0 + 0.5 * b1)
    expected = torch.stack([torch.stack([f0, f1, f2]), torch.stack([b0, b1, b2])]).unsqueeze(0)
    torch.testing.assert_close(diag_birnn(x, w, u, b), expected)


@pytest.mark.parametrize("fn", [diag_birnn, diag_birnn_reference])
def test_per_direction_rows_by_hand(fn):
    # Row 0 is the forward direction, row 1 the backward one: two steps worked out by hand.
    #   forward  (w, u, b) = (1, 0.5, 0):    f0 = tanh(1),            f1 = tanh(-2 + 0.5 f0)
    #   backward (w, u, b) = (2, -0.3, 0.1): g1 = tanh(2 (-2) + 0.1), g0 = tanh(2 (1) - 0.3 g1 + 0.1)
    x = torch.tensor([[[1.0, -2.0]]], dtype=torch.float64)
    w = torch.tensor([[1.0], [2.0]], dtype=torch.float64)
    u = torch.tensor([[0.5], [-0.3]], dtype=torch.float64)
    b = torch.tensor([[0.0], [0.1]], dtype=torch.float64)
    f0 = math.tanh(1.0)
    f1 = math.tanh(-2.0 + 0.5 * f0)
    g1 = math.tanh(-4.0 + 0.1)
    g0 = math.tanh(2.0 - 0.3 * g1 + 0.1)
    expected = torch.tensor([[[f0, f1], [g0, g1]]], dtype=torch.float64)
    torch.testing.assert_close(fn(x, w, u, b), expected, rtol=0, atol=1e-12)
    # the check tells the rows apart: the directions' parameters swapped give other numbers
    swapped = fn(x, w.flip(0), u.flip(0), b.flip(0))
    assert (swapped - expected).abs().max() > 0.1


def test_initialisation_is_the_authors():
    torch.manual_seed(0)
    m = DiagBiRNN(4096)
    assert torch.equal(m.w, torch.ones(4096)) and torch.equal(m.b, torch.zeros(4096))
    assert abs(m.u.std().item() - 0.01) < 1e-3 and abs(m.u.mean().item()) < 1e-3
    assert DiagBiRNN(8, shared=False).u.shape == (2, 8)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_whole_network_fast_equals_step_by_step(dtype):
    torch.manual_seed(0)
    fast = build_model({"name": "encdec_diag_birnn_skip"}, 50).to(dtype)
    slow = build_model({"name": "encdec_diag_birnn_skip", "diag_impl": "reference"}, 50).to(dtype)
    slow.load_state_dict(fast.state_dict())
    x = torch.randn(4, 3, 50, dtype=dtype)
    out_fast, out_slow = fast(x), slow(x)
    torch.testing.assert_close(out_fast, out_slow)
    out_fast.square().sum().backward()
    out_slow.square().sum().backward()
    if dtype == torch.float64:
        for (name, p), q in zip(fast.named_parameters(), slow.parameters(), strict=True):
            torch.testing.assert_close(p.grad, q.grad, rtol=1e-10, atol=1e-10, msg=name)
    else:
        # float32: tanh values a few ulps apart flip a decoder ReLU whose input sits within 1e-7 of 0
        # (measured: 1 of 15,872 here), which moves some gradient entries by more than rounding; the
        # recurrence itself is checked at float32 precision above, and the network exactly in float64
        g_fast = torch.cat([p.grad.flatten() for p in fast.parameters()])
        g_slow = torch.cat([p.grad.flatten() for p in slow.parameters()])
        assert ((g_fast - g_slow).norm() / g_slow.norm()).item() < 1e-3


@CUDA
@pytest.mark.parametrize("shared", [True, False])
def test_matches_reference_on_cuda(shared):
    x = torch.randn(8, 32, 40, device="cuda", requires_grad=True)
    w, u, b = params((32,) if shared else (2, 32), dtype=torch.float32, device="cuda", scale=0.3)
    fast, ref = grads(diag_birnn, x, w, u, b), grads(diag_birnn_reference, x, w, u, b)
    for a, r in zip(fast, ref, strict=True):
        assert a.device.type == "cuda"
        torch.testing.assert_close(a, r, rtol=1e-4, atol=1e-4)


@CUDA
def test_models_run_on_cuda():
    from motorsweep.models import MODELS

    for key in MODELS:
        model = build_model({"name": key}, 100, out_channels=3).cuda()
        out = model(torch.randn(2, 3, 100, device="cuda"))
        out.sum().backward()
        assert out.device.type == "cuda"

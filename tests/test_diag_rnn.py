"""The fast diagonal BiRNN against the plain step-by-step reference: forward and every gradient."""

from __future__ import annotations

import math

import pytest
import torch

from motorsweep.models import DiagBiRNN, build_model, diag_birnn, diag_birnn_reference

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


def params(shape, dtype=torch.float64, device="cpu", scale=0.5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [
        (torch.randn(shape, generator=g, dtype=dtype) * scale).to(device).requires_grad_() for _ in range(3)
    ]


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("length", [1, 2, 7])
def test_gradcheck_float64(shared, length):
    x = torch.randn(2, 3, length, dtype=torch.float64, requires_grad=True)
    w, u, b = params((3,) if shared else (2, 3))
    assert torch.autograd.gradcheck(diag_birnn, (x, w, u, b))


def grads(fn, x, w, u, b, seed=1):
    out = fn(x, w, u, b)
    g = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed), dtype=out.dtype).to(out.device)
    return (out, *torch.autograd.grad(out, (x, w, u, b), g))


@pytest.mark.parametrize("shared", [True, False])
def test_matches_reference_float32_at_realistic_size(shared):
    channels, length = 64, 91
    x = torch.randn(16, channels, length, requires_grad=True)
    w, u, b = params((channels,) if shared else (2, channels), dtype=torch.float32, scale=0.3)
    fast, ref = grads(diag_birnn, x, w, u, b), grads(diag_birnn_reference, x, w, u, b)
    for name, a, r in zip(("h", "dx", "dw", "du", "db"), fast, ref, strict=True):
        assert a.shape == r.shape, name
        # reductions over 16 x 91 terms differ in summation order only
        torch.testing.assert_close(a, r, rtol=1e-4, atol=1e-4, msg=name)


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


def test_whole_network_fast_equals_step_by_step():
    torch.manual_seed(0)
    fast = build_model({"name": "encdec_diag_birnn_skip"}, 50)
    slow = build_model({"name": "encdec_diag_birnn_skip", "diag_impl": "reference"}, 50)
    slow.load_state_dict(fast.state_dict())
    x = torch.randn(4, 3, 50)
    out_fast, out_slow = fast(x), slow(x)
    torch.testing.assert_close(out_fast, out_slow)
    out_fast.square().sum().backward()
    out_slow.square().sum().backward()
    for (name, p), q in zip(fast.named_parameters(), slow.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-5, msg=name)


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

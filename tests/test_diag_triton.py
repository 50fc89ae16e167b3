"""The CUDA path of the diagonal BiRNN (Triton kernels), checked without a GPU through Triton's interpreter.

TRITON_INTERPRET=1 must be set before Triton compiles the kernels, i.e. before `diag_triton` is
imported, so the checks run in a fresh interpreter process on CPU tensors.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap

import pytest
import torch

pytestmark = pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton is not installed")

CHECKS = textwrap.dedent(
    """
    import torch
    from motorsweep.models.diag_rnn import _DiagBiRecurrenceNumba, diag_birnn_reference
    from motorsweep.models.diag_triton import diag_birnn_triton

    def case(n, c, length, shared, seed, scale=1.0, channels_last=False, dtype=torch.float32):
        g = torch.Generator().manual_seed(seed)
        shape = (c,) if shared else (2, c)
        x = torch.randn(n, c, length, generator=g, dtype=torch.float64) * scale
        w = 1 + 0.3 * torch.randn(shape, generator=g, dtype=torch.float64)
        u = 0.6 * torch.randn(shape, generator=g, dtype=torch.float64)
        b = 0.1 * torch.randn(shape, generator=g, dtype=torch.float64)
        seed_grad = torch.randn(n, 2 * c, length, generator=g, dtype=torch.float64)
        x = x.to(dtype).double()  # the truth sees the input the kernel sees (bf16 rounds it)

        def run(fn, dt, layout_last=False):
            xs = x.to(dt)
            if layout_last:  # the channels-last convolution's output: (B, L, C) memory viewed as (B, C, L)
                xs = xs.transpose(1, 2).contiguous().transpose(1, 2)
            xs.requires_grad_()
            ps = [p.to(torch.float32 if dt != torch.float64 else dt).requires_grad_() for p in (w, u, b)]
            out = fn(xs, *ps)
            grads = torch.autograd.grad(out, (xs, *ps), seed_grad.to(out.dtype))
            return out, grads

        out, grads = run(diag_birnn_triton, dtype, channels_last)
        assert out.dtype == torch.float32 and out.shape == (n, 2 * c, length), (out.dtype, out.shape)
        assert grads[0].dtype == dtype, grads[0].dtype
        truth, truth_grads = run(diag_birnn_reference, torch.float64)
        for name, a, r in zip(("h", "dx", "dw", "du", "db"), (out, *grads), (truth, *truth_grads)):
            assert a.shape == r.shape, (name, a.shape, r.shape)
            # float32 arithmetic; parameter gradients sum n * length terms; dx comes back in x's dtype
            rtol = 8e-3 if name == "dx" and dtype == torch.bfloat16 else 1e-4
            torch.testing.assert_close(
                a.double(), r, rtol=rtol, atol=2e-5 * length, msg=lambda m: f"{name}: {m}"
            )
        if dtype == torch.float32:
            # the numba CPU kernel does the forward's arithmetic in the same order with the same tanh
            numba_out = _DiagBiRecurrenceNumba.apply(x.float(), *(p.float() for p in (w, u, b)))
            assert torch.equal(out, numba_out), (out - numba_out).abs().max()
        print("ok", n, c, length, shared, dtype, channels_last)

    case(2, 3, 1, True, 0)
    case(2, 3, 2, False, 1)
    case(3, 5, 23, True, 2, scale=3.0)  # 5 channels: a masked channel block; scale 3 saturates tanh
    case(4, 64, 50, False, 3, channels_last=True)
    case(2, 130, 9, False, 4)  # two channel blocks of 128
    case(2, 16, 12, True, 5, dtype=torch.bfloat16)  # autocast hands the recurrence bf16 activations
    """
)


def test_triton_kernels_match_the_reference_in_the_interpreter():
    env = {**os.environ, "TRITON_INTERPRET": "1"}
    out = subprocess.run([sys.executable, "-c", CHECKS], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.count("ok") == 6, out.stdout


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_dispatch_uses_triton_and_matches_numba():
    from motorsweep.models import diag_birnn
    from motorsweep.models.diag_rnn import _triton_kernels

    assert _triton_kernels() is not None
    g = torch.Generator().manual_seed(0)
    x = torch.randn(8, 32, 77, generator=g)
    w, u, b = (torch.randn(2, 32, generator=g) * 0.5 for _ in range(3))
    cpu = diag_birnn(x, w, u, b)
    dev = diag_birnn(*(t.cuda() for t in (x, w, u, b)))
    torch.testing.assert_close(dev.cpu(), cpu, rtol=1e-5, atol=1e-6)


@pytest.mark.filterwarnings("ignore:TRITON_DEFAULT_FP_FUSION")  # Triton 3.9's note on a coming default
@pytest.mark.parametrize("arch", [80, 90])
def test_triton_kernels_compile_for_cuda_without_a_gpu(arch):
    # the interpreter runs the kernels as Python; this compiles them as a GPU would (Triton IR -> PTX ->
    # cubin with the ptxas Triton ships), for float32 and bf16 inputs: what the interpreter may let pass
    import triton
    from triton.backends.compiler import GPUTarget
    from triton.compiler import ASTSource

    from motorsweep.models import diag_triton

    target = GPUTarget("cuda", arch, 32)
    forward = ["x_ptr", "w_ptr", "u_ptr", "b_ptr", "out_ptr"]
    backward = ["x_ptr", "h_ptr", "g_ptr", "w_ptr", "u_ptr", "dx_ptr", "dw_ptr", "du_ptr", "db_ptr"]
    for kernel, pointers, ints, block in (
        (diag_triton._forward_kernel, forward, ["L", "C"], 64),
        (diag_triton._backward_kernel, backward, ["B", "L", "C"], 128),
    ):
        for x_type in ("*fp32", "*bf16"):
            signature = {p: "*fp32" for p in pointers} | {"x_ptr": x_type}
            signature |= {n: "i32" for n in ints} | {"BLOCK_C": "constexpr"}
            compiled = triton.compile(ASTSource(kernel, signature, {"BLOCK_C": block}), target=target)
            assert compiled.asm.get("cubin"), (kernel.__name__, x_type)

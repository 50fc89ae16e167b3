"""numba CPU kernels of the bidirectional diagonal recurrence: forward and backward in one pass each.

    h_t = tanh(w * x_t + u * h_{t-1} + b)        (forward direction; the backward one runs t = L-1 .. 0)

Layout: channels last, x (B, L, C) as the channels-last convolution before it leaves it, output
(B, L, 2C) = cat[fwd, bwd] on channels written in place, so no transposes happen outside or inside. Each
batch row is one `prange` task; a time step is a loop over contiguous channels, which LLVM turns into
SIMD code; the time loop itself stays sequential.

float32 uses `tanh32`, a rational approximation that vectorises (libm's tanhf is a scalar call, ~10x
slower here without Intel's SVML); its largest error is 4e-7 absolute over the whole real line (a few
float32 ulps; torch.tanh is within one). float64 (gradcheck) uses math.tanh, exact to double precision.
`tanh32_`, the same rational form in place over an array, is the RNN skips' float32 tanh (`elman`).
The backward is the reverse-time recurrence dz_t = (dh_t + u * dz_{t+1}) * (1 - h_t^2) on the saved
outputs; per-row partial sums of dw, du, db come back as (B, 2, C) and the caller sums them over B.
fastmath stays off: the same inputs give the same bits on every run and thread count.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types
from numba.extending import overload

_HI = np.float32(7.99881172180175781)  # beyond it the rational form is past its fitted range: tanh ~ +-1
_TINY = np.float32(0.0004)  # below it tanh(v) == v to float32 precision


def set_threads(n: int) -> None:
    """Run the kernels' `prange` loops on at most `n` threads (in the calling thread, as numba's setting
    is per thread), so a job limited to n torch threads does not oversubscribe the cores."""
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))


@numba.njit(cache=True, inline="always")
def _rational(x):
    """The 13/6 rational form of tanh on x already clamped to [-_HI, _HI] (Eigen's fast float tanh)."""
    f = np.float32
    x2 = x * x
    p = x2 * f(-2.76076847742355e-16) + f(2.00018790482477e-13)
    p = x2 * p + f(-8.60467152213735e-11)
    p = x2 * p + f(5.12229709037114e-08)
    p = x2 * p + f(1.48572235717979e-05)
    p = x2 * p + f(6.37261928875436e-04)
    p = x2 * p + f(4.89352455891786e-03)
    p = x * p
    q = x2 * f(1.19825839466702e-06) + f(1.18534705686654e-04)
    q = x2 * q + f(2.26843463243900e-03)
    q = x2 * q + f(4.89352518554385e-03)
    return p / q


@numba.njit(cache=True, inline="always")
def tanh32(v):
    """float32 tanh as a 13/6 rational function (Eigen's fast float tanh); max abs error 4e-7."""
    x = min(max(v, -_HI), _HI)
    return v if abs(v) < _TINY else _rational(x)


@numba.njit(cache=True, inline="always")
def tanh32_lane(v):
    """tanh32 with the clamp as selects and no small-argument branch, so a loop over it vectorises (the
    LSTM's gates in `lstm`, `tanh32_`); the same error, 3.6e-7 (below)."""
    x = v if v < _HI else _HI
    return _rational(x if x > -_HI else -_HI)


@numba.njit(cache=True, error_model="numpy")
def tanh32_(a):
    """In place over a C-contiguous float32 array: the rational form with the clamp as selects, no
    small-argument branch and numpy's error model (no zero-division check; the `prange` kernels have it
    already), so the loop vectorises (any of the three kept it scalar, 2-7x slower; torch.tanh_ on CPU
    took 4.5x as long for a 256 x 256 block, 1 thread). Error against float64
    tanh: 3.6e-7 absolute and relative over the whole line, small arguments included (torch's 3e-8)."""
    flat = a.reshape(a.size)
    for i in range(flat.size):
        flat[i] = tanh32_lane(flat[i])


def tanh(v):
    """tanh32 for float32, math.tanh otherwise (chosen when numba compiles the caller)."""
    return math.tanh(v)


def tanh_lane(v):
    """tanh32_lane for float32, math.tanh otherwise: for loops that must vectorise (`lstm`'s gates)."""
    return math.tanh(v)


def _float32_as(f32):
    """An overload: `f32` for a float32 argument, math.tanh (float64: exact, for gradcheck) otherwise."""

    def by_type(v):
        if v == types.float32:
            return lambda v: f32(v)
        return lambda v: math.tanh(v)

    return by_type


overload(tanh)(_float32_as(tanh32))
overload(tanh_lane)(_float32_as(tanh32_lane))


@numba.njit(cache=True, parallel=True)
def forward(x, w, u, b, out):
    """x (B, L, C); w, u, b (2, C) per direction; out (B, L, 2C) <- cat[h_fwd, h_bwd] on channels."""
    n, length, c_n = x.shape
    for i in numba.prange(n):
        # the recurrence runs in thread-local tiles, which LLVM knows alias nothing, so the channel loop
        # vectorises (written straight into `out`, it ran 2x slower)
        xt = np.empty((length, c_n), dtype=x.dtype)
        ht = np.empty((length, c_n), dtype=x.dtype)
        for d in range(2):
            o = d * c_n
            for t in range(length):
                for c in range(c_n):
                    xt[t, c] = w[d, c] * x[i, t, c] + b[d, c]
            first, stop, step = (0, length, 1) if d == 0 else (length - 1, -1, -1)
            for c in range(c_n):
                ht[first, c] = tanh(xt[first, c])
            for t in range(first + step, stop, step):
                for c in range(c_n):
                    ht[t, c] = tanh(xt[t, c] + u[d, c] * ht[t - step, c])
            for t in range(length):
                for c in range(c_n):
                    out[i, t, o + c] = ht[t, c]


@numba.njit(cache=True, parallel=True)
def backward(x, h, g, w, u, dx, dw, du, db):
    """x (B, L, C), h and g = dLoss/dh (B, L, 2C); w, u (2, C).

    Writes dx (B, L, C) and the per-row partial sums dw, du, db (B, 2, C).
    """
    n, length, c_n = x.shape
    one = np.ones(1, dtype=x.dtype)[0]  # a bare 1 would promote float32 arithmetic to float64
    for i in numba.prange(n):
        dz = np.empty((length, c_n), dtype=x.dtype)
        for t in range(length):
            for c in range(c_n):
                dx[i, t, c] = 0
        for d in range(2):
            o = d * c_n
            # the reverse of this direction's time order: the forward one ends at L-1
            last, stop, step = (length - 1, -1, -1) if d == 0 else (0, length, 1)
            for c in range(c_n):
                hl = h[i, last, o + c]
                dz[last, c] = g[i, last, o + c] * (one - hl * hl)
            for t in range(last + step, stop, step):
                for c in range(c_n):
                    ht = h[i, t, o + c]
                    dz[t, c] = (g[i, t, o + c] + u[d, c] * dz[t - step, c]) * (one - ht * ht)
            # h_{t-1} of this direction feeds step t through u: t-1 forward, t+1 backward
            prev = -1 if d == 0 else 1
            t0, t1 = (1, length) if d == 0 else (0, length - 1)
            for c in range(c_n):
                dw[i, d, c] = 0
                du[i, d, c] = 0
                db[i, d, c] = 0
            for t in range(length):
                for c in range(c_n):
                    dx[i, t, c] += w[d, c] * dz[t, c]
                    dw[i, d, c] += dz[t, c] * x[i, t, c]
                    db[i, d, c] += dz[t, c]
            for t in range(t0, t1):
                for c in range(c_n):
                    du[i, d, c] += dz[t, c] * h[i, t + prev, o + c]

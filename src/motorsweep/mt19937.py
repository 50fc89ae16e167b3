"""torch's CPU generator stream (MT19937) run in numba: nn.Dropout's mask and randperm's first k.

Both read the generator's state (`Generator.get_state()`, the layout of ATen's `CPUGeneratorImplState`),
run the same Mersenne Twister stream in numba, a whole 624-word block at a time (twist and temper are
loops LLVM vectorises), and hand the advanced state back: the identical result and the identical
generator state after, so seeded runs give the numbers torch's own calls give.

**The dropout mask** (`mask`). On CPU, `bernoulli_(keep)` compares one float64 uniform per element with
`keep` (1.6 ms for a 256 x 512 mask). Drawing those uniforms in bulk with `uniform_` still runs the
twister one word at a time behind its lock: 0.6 ms, 8 % of an FFNN training step at 2 threads. Here the
scaled mask is written directly: 0.25 ms for that mask on an AVX-512 Intel CPU, 0.21 on an AVX2 AMD one,
where bernoulli_ takes 1.9. A float64 uniform takes two words, hi then lo: u = ((hi << 32 | lo) & (2^53 -
1)) / 2^53, as ATen's `uniform_real_distribution<double>` builds it. So u < keep is the integer test
((hi & (2^21 - 1)) << 32 | lo) < ceil(keep * 2^53).

**An epoch's window subset** (`randperm_head`). Training draws `windows_per_epoch` windows as the first k
of `torch.randperm(n)`: a Fisher-Yates shuffle of all n windows, one word and one swap into an n-long
array per window, 79 ms for the CPU dataset's 1.5 million training windows and 2 s for 25 million, every
epoch. Its first k entries are final after its first k swaps, so those run on a small open-addressing
table of the positions they moved, and the other n - 1 - k words are only stepped past (twisted, never
tempered): 1.1 and 9 ms.

Each checks itself against torch's own call once per process on a scratch generator. Where anything
differs (another torch build, another generator) `mask` returns None, so the caller draws with torch,
and `randperm_head` calls torch.randperm itself.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

N, M = 624, 397  # MT19937's state words and its twist offset
_U = np.uint32
_STATE_BYTES = 5056  # sizeof(CPUGeneratorImplState)
_LEFT, _NEXT, _WORDS = 8, 16, 24  # its offsets: int32 left, uint64 next, uint64 state[624]
_checked: bool | None = None  # the mask's self-check verdict, once per process
_perm_checked: bool | None = None  # randperm_head's


@numba.njit(cache=True, inline="always")
def _twist(mt, new):
    """The next 624 words of state, in place (`new` is scratch): MT19937's recurrence, in three loops
    without a dependence shorter than the vector width."""
    for i in range(N - 1):
        y = (mt[i] & _U(0x80000000)) | (mt[i + 1] & _U(0x7FFFFFFF))
        new[i] = (y >> _U(1)) ^ (_U(0x9908B0DF) * (y & _U(1)))
    for i in range(N - M):
        new[i] ^= mt[i + M]
    for i in range(N - M, N - 1):
        new[i] ^= new[i + M - N]  # reads a word already twisted, 227 before
    y = (mt[N - 1] & _U(0x80000000)) | (new[0] & _U(0x7FFFFFFF))
    new[N - 1] = new[M - 1] ^ (y >> _U(1)) ^ (_U(0x9908B0DF) * (y & _U(1)))
    for i in range(N):
        mt[i] = new[i]


@numba.njit(cache=True, inline="always")
def _temper(mt, out):
    for i in range(N):
        y = mt[i]
        y ^= y >> _U(11)
        y ^= (y << _U(7)) & _U(0x9D2C5680)
        y ^= (y << _U(15)) & _U(0xEFC60000)
        y ^= y >> _U(18)
        out[i] = y


@numba.njit(cache=True, inline="always")
def _pairs(words, out, limit, scale):
    """out[j] = scale where the float64 uniform of words[2j], words[2j + 1] is below keep, else 0.

    Signed: v < 2^53, and AVX2 has a signed 64-bit compare but no unsigned one. Called on views that
    start at offset 0, so LLVM vectorises the stride-2 loads on AVX2 too: both together 6x faster on an
    AVX2 CPU than the same loop in place in `_fill` on unsigned words (0.16 against 0.99 ms for a 256 x
    512 mask)."""
    for j in range(out.size):
        hi = np.int64(words[2 * j] & _U(0x1FFFFF))
        v = (hi << np.int64(32)) | np.int64(words[2 * j + 1])
        out[j] = scale if v < limit else 0.0


@numba.njit(cache=True)
def _fill(mt, pos, out, limit, scale):
    """out[k] = scale where the k-th float64 uniform of the stream is below keep (limit = ceil(keep *
    2^53)), else 0. mt: the state words, pos: the index of the next word to read (N: twist first).
    Advances mt and returns the new pos."""
    new = np.empty(N, np.uint32)
    words = np.empty(N + 1, np.uint32)  # words[0]: a pair's hi word carried over from the last block
    _temper(mt, words[1:])
    first = pos + 1  # where the next unread word sits in `words`
    k, n = 0, out.size
    while k < n:
        pairs = min((N + 1 - first) // 2, n - k)
        _pairs(words[first:first + 2 * pairs], out[k:k + pairs], limit, scale)
        k += pairs
        first += 2 * pairs
        pos = first - 1
        if k < n:
            carry = first == N  # one word left in the block: the next pair's hi
            if carry:
                words[0] = words[N]
            _twist(mt, new)
            _temper(mt, words[1:])
            first, pos = (0, 0) if carry else (1, 0)
    return pos


def _read(gen: torch.Generator) -> tuple[torch.Tensor, np.ndarray, int]:
    """The generator's raw state, its 624 words and the index of the next word to read (N: twist first)."""
    raw = gen.get_state()
    state = raw.numpy()
    left = int(state[_LEFT:_LEFT + 4].view(np.int32)[0])
    nxt = int(state[_NEXT:_NEXT + 8].view(np.uint64)[0])
    mt = state[_WORDS:_WORDS + 8 * N].view(np.uint64).astype(np.uint32)
    # ATen's engine twists when `left` reaches 1 (also right after seeding, where next is 0)
    return raw, mt, nxt if left > 1 else N


def _write(gen: torch.Generator, raw: torch.Tensor, mt: np.ndarray, pos: int) -> None:
    state = raw.numpy()
    state[_WORDS:_WORDS + 8 * N].view(np.uint64)[:] = mt
    state[_LEFT:_LEFT + 4].view(np.int32)[0] = N + 1 - pos
    state[_NEXT:_NEXT + 8].view(np.uint64)[0] = pos
    gen.set_state(raw)


def _draw(shape: tuple[int, ...], keep: float, dtype: torch.dtype, gen: torch.Generator) -> torch.Tensor:
    scale = torch.ones(1, dtype=dtype).div_(keep).item()  # the value F.dropout's mask / keep holds
    out = torch.empty(shape, dtype=dtype)
    if out.numel() == 0:
        return out
    raw, mt, pos = _read(gen)
    limit = np.int64(np.ceil(keep * 2.0**53))
    pos = _fill(mt, pos, out.numpy().reshape(-1), limit, scale)
    _write(gen, raw, mt, pos)
    return out


def _twins(seed: int, offset: int) -> tuple[torch.Generator, torch.Generator]:
    """Two scratch generators at the same point of one stream: `offset` float64 draws after `seed`."""
    pair = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
    for g in pair:
        torch.empty(offset, dtype=torch.float64).uniform_(generator=g)
    return pair


def _self_check() -> bool:
    """Whether `_draw` gives `uniform_`'s mask and leaves the generator as `uniform_` does, from a few
    positions in the stream (odd ones make every pair straddle a block)."""
    if torch.default_generator.get_state().numel() != _STATE_BYTES:
        return False
    for offset, size, keep in ((0, 1500, 0.5), (1, 700, 0.8), (311, 5, 0.25), (623, 1248, 0.5)):
        ours, ref = _twins(7, offset)
        got = _draw((size,), keep, torch.float32, ours)
        want = torch.empty(size, dtype=torch.float64).uniform_(generator=ref).lt_(keep).float().div_(keep)
        if not (torch.equal(got, want) and torch.equal(ours.get_state(), ref.get_state())):
            return False
    return True


def mask(shape: tuple[int, ...], keep: float, dtype: torch.dtype) -> torch.Tensor | None:
    """`torch.empty(shape, dtype=float64).uniform_().lt_(keep).to(dtype).div_(keep)` on the default CPU
    generator, with the same bits and the generator advanced the same; None where this build's generator
    is not the one this module reads (then draw with torch)."""
    global _checked
    if dtype not in (torch.float32, torch.float64) or not 0 < keep < 1:
        return None
    if _checked is None:
        _checked = _self_check()
    return _draw(shape, keep, dtype, torch.default_generator) if _checked else None


@numba.njit(cache=True, inline="always")
def _slot(keys, key, mask):
    """Where `key` sits in the open-addressing table `keys` (-1: empty), or the empty slot it would take."""
    s = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(32)) & mask
    while keys[s] != -1 and keys[s] != key:
        s = (s + 1) & mask
    return s


@numba.njit(cache=True)
def _head(mt, pos, n, out):
    """out[i] for i < k = out.size: the first k entries of torch.randperm(n) drawn from the stream at (mt,
    pos), ATen's Fisher-Yates (for i < n - 1: z = word % (n - i), swap r[i] and r[i + z]) on a table of
    the positions it moved; then the stream stepped past the rest of randperm's n - 1 words. Advances mt
    and returns the new pos."""
    k = out.size
    new = np.empty(N, np.uint32)
    words = np.empty(N, np.uint32)
    size = 16
    while size < 2 * k:  # at most k positions are ever moved: the table stays at most half full
        size *= 2
    keys = np.full(size, -1, np.int64)  # position -> its value, where moved
    vals = np.empty(size, np.int64)
    mask = size - 1
    if pos >= N:
        _twist(mt, new)
        pos = 0
    _temper(mt, words)
    for i in range(k):
        if pos == N:
            _twist(mt, new)
            _temper(mt, words)
            pos = 0
        j = i + np.int64(words[pos]) % (n - i)
        pos += 1
        s = _slot(keys, i, mask)
        here = vals[s] if keys[s] == i else i  # r[i] is final after this swap (later ones reach past i)
        if j == i:
            out[i] = here
        else:
            s = _slot(keys, j, mask)
            out[i] = vals[s] if keys[s] == j else j
            keys[s] = j
            vals[s] = here
    rest = n - 1 - k  # randperm's other draws: only the state moves
    while rest > 0:
        if pos == N:
            _twist(mt, new)
            pos = 0
        step = min(rest, N - pos)
        pos += step
        rest -= step
    return pos


def _drawn_head(n: int, k: int, gen: torch.Generator) -> torch.Tensor:
    """`_head` on the generator's own stream, its state advanced."""
    raw, mt, pos = _read(gen)
    out = np.empty(k, np.int64)
    _write(gen, raw, mt, _head(mt, pos, n, out))
    return torch.from_numpy(out)


def _perm_self_check() -> bool:
    """Whether `_head` gives randperm's first k and leaves the generator as randperm does, for small and
    odd sizes, from several points of the stream."""
    if torch.default_generator.get_state().numel() != _STATE_BYTES:
        return False
    for offset, n, k in ((0, 10, 3), (1, 1000, 999), (623, 5000, 100), (5, 70_001, 1500)):
        ours, ref = _twins(11, offset)
        got, want = _drawn_head(n, k, ours), torch.randperm(n, generator=ref)[:k]
        if not (torch.equal(got, want) and torch.equal(ours.get_state(), ref.get_state())):
            return False
    return True


def randperm_head(n: int, k: int, generator: torch.Generator) -> torch.Tensor:
    """`torch.randperm(n, generator=generator)[:k]` for a CPU generator: the same int64 indices and the
    generator advanced the same, in k table steps and n / 624 twists instead of n swaps."""
    global _perm_checked
    fast = 0 < k < n < 2**32 // 20 and generator.device.type == "cpu"  # (ATen draws 64-bit words above)
    if fast and _perm_checked is None:
        _perm_checked = _perm_self_check()
    if not (fast and _perm_checked):
        return torch.randperm(n, generator=generator)[:k]
    return _drawn_head(n, k, generator)

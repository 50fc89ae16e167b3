"""What the CPU computes in hardware: some faster paths pay on one kind of CPU and not another.

Each path that depends on it has its own predicate with the figures it was kept on
(`nhwc.im2col_convs_pay`, `recurrent.small_rnns_pay`, `step_head.conv_backward_pays`); this is the one
test of the CPU they share.
"""

from __future__ import annotations

import torch


def cpu_avx2_widest() -> bool:
    """Whether this CPU's widest vectors are AVX2 (as on AMD's Zen 3), not AVX-512."""
    return torch.backends.cpu.get_cpu_capability() == "AVX2"


def cpu_bf16_native() -> bool:
    """Whether this CPU computes bf16 in hardware (AVX512-BF16 or AMX), so bf16 autocast pays there."""
    return torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()

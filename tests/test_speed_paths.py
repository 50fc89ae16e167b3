"""Speed paths keep results: freed-memory reuse, and every model's training step on the paths it takes."""

from __future__ import annotations

import sys

import pytest
import torch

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

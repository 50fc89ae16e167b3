"""Seeds of a dataset's experiments, shared by every kind (generate.py's sim, sensor.py).

A module of its own so that the kinds' modules and generate.py (which dispatches to them) import it
without importing each other.
"""

from __future__ import annotations

import numpy as np


def experiment_seed(dataset_seed: int, index: int) -> int:
    """Seed of experiment `index`: independent streams per (dataset seed, index), 32-bit.

    Adding experiments to a dataset keeps the seeds of the existing ones.
    """
    return int(np.random.SeedSequence([int(dataset_seed), int(index)]).generate_state(1)[0])

"""Why training stopped: early stopping on a relative improvement, and convergence at the step cap."""

import torch

from motorsweep.config import TrainerConfig
from motorsweep.train.loop import fit


def _data(n: int = 64, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 2, 16, generator=g)
    return torch.utils.data.TensorDataset(x, 0.5 * x[:, :1] - 0.2 * x[:, 1:])


def _fit(**trainer):
    torch.manual_seed(0)
    model = torch.nn.Conv1d(2, 1, 1)
    cfg = TrainerConfig(batch_size=16, windows_per_epoch=None, val_windows=None, progress=False, **trainer)
    return fit(model, torch.nn.functional.mse_loss, _data(), _data(seed=1), cfg, torch.device("cpu"), 0,
               log=lambda _: None)


def test_a_run_whose_loss_stalls_stops_on_patience():
    # lr so small that nothing changes: epoch 1 is the only improvement, then 3 bad epochs
    r = _fit(lr=1e-12, epochs=20, patience=3, min_improvement=0.01)
    assert r.stopped == "early_stopping" and r.epochs_run == 4 and r.best_epoch == 1


def test_improvements_below_min_improvement_count_as_bad_epochs():
    # a learning rate that still improves every epoch, but by far less than 50 %
    slow = _fit(lr=1e-3, epochs=6, patience=3, min_improvement=0.5)
    assert slow.stopped == "early_stopping" and slow.epochs_run == 4
    assert slow.best_epoch == 4  # the best weights are kept however small the gain
    assert _fit(lr=1e-3, epochs=6, patience=3, min_improvement=0.0).stopped == "epochs"


def test_a_run_that_reaches_the_cap_converged_or_still_falling():
    assert _fit(lr=1e-12, epochs=4, patience=10, plateau_epochs=2).stopped == "plateau"
    assert _fit(lr=1e-3, epochs=4, patience=10, plateau_epochs=2).stopped == "epochs"

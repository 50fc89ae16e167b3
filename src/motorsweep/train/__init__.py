"""Training and evaluation: one loop for every model, one job function for every run."""

from motorsweep.train.loop import NonFiniteLoss, TrainResult, fit, pick_device

__all__ = ["NonFiniteLoss", "TrainResult", "fit", "pick_device"]

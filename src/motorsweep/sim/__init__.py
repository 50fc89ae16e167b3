"""Physics simulator of the paper's 4 kW induction motor under indirect rotor-flux-oriented speed control.

    from motorsweep.sim import sim_config, simulate
    cfg = sim_config({"motor": {"J": 0.09}})
    x = simulate(cfg, seeds=[0, 1, 2], duration_s=60.0)   # (3, 15000, 9) float32, CHANNELS order

Pieces: params.py (config tree, §2 defaults), profiles.py (seeded references), kernel.py (numba: plant
RK4 + controller + load + logger), simulate.py (batched API). docs/reference.md §2 is the reference.
"""

from .params import (
    ControllerParams,
    IntegrationParams,
    LoadParams,
    LoggingParams,
    MotorParams,
    PlantEffects,
    ProfileParams,
    SimConfig,
    sim_config,
)
from .simulate import SIM_VERSION, n_samples, simulate

__all__ = [
    "SIM_VERSION",
    "ControllerParams",
    "IntegrationParams",
    "LoadParams",
    "LoggingParams",
    "MotorParams",
    "PlantEffects",
    "ProfileParams",
    "SimConfig",
    "n_samples",
    "sim_config",
    "simulate",
]

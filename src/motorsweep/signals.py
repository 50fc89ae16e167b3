"""The signals every dataset carries (docs/reference.md §1): names, units, model inputs and targets."""

from __future__ import annotations

SAMPLE_RATE_HZ = 250.0

# Stored channel order of every dataset array (T, len(CHANNELS)), float32.
CHANNELS: tuple[str, ...] = (
    "u_d",
    "u_q",
    "i_d",
    "i_q",
    "omega_r",
    "omega_s",
    "torque",
    "speed_ref",
    "load_ref",
)

UNITS: dict[str, str] = {
    "u_d": "V",
    "u_q": "V",
    "i_d": "A",
    "i_q": "A",
    "omega_r": "rad/s",  # electrical: pole pairs x mechanical
    "omega_s": "rad/s",
    "torque": "N*m",
    "speed_ref": "rad/s",  # electrical, like omega_r
    "load_ref": "N*m",
}

DESCRIPTIONS: dict[str, str] = {
    "u_d": "stator voltage, d axis of the controller's rotating frame (commanded)",
    "u_q": "stator voltage, q axis (commanded)",
    "i_d": "stator current, d axis",
    "i_q": "stator current, q axis",
    "omega_r": "rotor speed, electrical",
    "omega_s": "stator pulsation = speed of the dq frame",
    "torque": "electromagnetic torque",
    "speed_ref": "speed reference of the experiment (analysis only)",
    "load_ref": "load-torque reference of the experiment (analysis only)",
}

INPUTS: tuple[str, ...] = ("u_d", "u_q", "omega_r")
TARGETS: tuple[str, ...] = ("i_d", "i_q", "torque")


def channel_index(names: str | list[str] | tuple[str, ...]) -> list[int]:
    """Column indices of `names` in CHANNELS; a clear error names an unknown channel."""
    if isinstance(names, str):
        names = [names]
    out = []
    for n in names:
        if n not in CHANNELS:
            raise ValueError(f"unknown channel {n!r}; channels are {', '.join(CHANNELS)}")
        out.append(CHANNELS.index(n))
    return out

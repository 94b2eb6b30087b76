"""Plain data exchanged between the I/O layer and the control laws (SI units)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TendonMeasurement:
    """One sampling period's sensor set as the controller sees it."""

    t: float                      # s, k * period (k from the frames' alive counters)
    q: np.ndarray                 # rad, link encoders
    theta: np.ndarray             # rad, motor encoders
    tension: np.ndarray           # N, load cells
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    # Velocities exist only in a continuous-time simulation (`hil sim --continuous`), where
    # the full-state law (FSFB, Ch.2) is given the plant's true q' and theta'. On the bus
    # they are None and a law that needs them estimates them from encoder counts.
    qd: np.ndarray | None = None          # rad/s
    theta_d: np.ndarray | None = None     # rad/s


@dataclass
class TendonCommand:
    """Motor torques the law asks for (N m); the amplifier layer turns them into current."""

    tau: np.ndarray
    enable: bool = True

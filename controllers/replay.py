"""Open-loop torque replay, registry name `replay`: plays a table `t, tau_1..tau_m` from CSV.

The table is read once at construction (a header row is allowed). Between rows the
torque of the last row at or before t is held (zero-order hold, what an amplifier
sees); after the last row `after_end` decides: `hold` keeps the last row, `zero`
commands zero torque. Times must be strictly increasing. For identification on the
real rig; the link trajectory is ignored (it is only logged as q_d).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from psfb_hil.controllers.base import Controller, register
from psfb_hil.models.signals import TendonCommand, TendonMeasurement
from psfb_hil.models.validate import ConfigError, require


def load_torque_table(path: Path, m: int) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise ConfigError(f"gains.replay.table: file not found: {path}")
    rows: list[list[float]] = []
    with path.open(newline="") as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            if not row or row[0].strip().startswith("#"):
                continue
            try:
                vals = [float(x) for x in row]
            except ValueError as exc:
                if not rows and lineno == 1:
                    continue                  # header
                raise ConfigError(f"{path}:{lineno}: not a number in {row!r}") from exc
            if len(vals) != m + 1:
                raise ConfigError(f"{path}:{lineno}: expected t and {m} torques, got {len(vals)} columns")
            rows.append(vals)
    if not rows:
        raise ConfigError(f"{path}: torque table is empty")
    arr = np.array(rows)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{path}: non-finite value in torque table")
    if np.any(np.diff(arr[:, 0]) <= 0):
        raise ConfigError(f"{path}: times must be strictly increasing")
    return arr[:, 0], arr[:, 1:]


@register("replay")
class Replay(Controller):
    gain_keys = {"table", "after_end", "source"}

    def __init__(self, model, gains, trajectory, period_s, base_dir=None):
        super().__init__(model, gains, trajectory, period_s)
        table = Path(str(require(gains, "table", "gains.replay", str)))
        if not table.is_absolute() and base_dir is not None:
            table = Path(base_dir) / table
        self.times, self.torques = load_torque_table(table, model.m)
        self.after_end = gains.get("after_end", "hold")
        if self.after_end not in ("hold", "zero"):
            raise ConfigError(f"gains.replay.after_end: expected 'hold' or 'zero', got {self.after_end!r}")
        self.row = -1

    def reset(self, meas: TendonMeasurement) -> None:
        self.row = -1

    def step(self, t: float, meas: TendonMeasurement) -> TendonCommand:
        i = int(np.searchsorted(self.times, t + 1e-12, side="right")) - 1
        self.row = i
        if i < 0:
            return TendonCommand(tau=np.zeros(self.model.m))
        if i == len(self.times) - 1 and t > self.times[-1] and self.after_end == "zero":
            return TendonCommand(tau=np.zeros(self.model.m))
        return TendonCommand(tau=self.torques[i].copy())

    def state(self):
        return {"row": np.array([self.row])}

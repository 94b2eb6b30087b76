"""Small helpers to validate YAML-loaded mappings into typed values.

Every failure raises ConfigError with one line that names the key path and the
problem; the CLI prints that line and exits with code 2.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np


from psfb_hil.models.errors import ConfigError, HilError  # noqa: F401  (re-exported: every layer imports it from here)


_MISSING = object()


def require(cfg: dict, key: str, where: str, typ: type | tuple | None = None) -> Any:
    if not isinstance(cfg, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(cfg).__name__}")
    if key not in cfg:
        raise ConfigError(f"{where}.{key}: missing required key")
    val = cfg[key]
    if typ is not None and not isinstance(val, typ):
        names = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
        raise ConfigError(f"{where}.{key}: expected {names}, got {type(val).__name__} ({val!r})")
    return val


def as_float(val: Any, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(val, str):
        # PyYAML (YAML 1.1) reads "1.48e8" as a string; accept plain numeric strings
        try:
            val = float(val)
        except ValueError as exc:
            raise ConfigError(f"{where}: expected a number, got {val!r}") from exc
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {type(val).__name__} ({val!r})")
    x = float(val)
    if not math.isfinite(x):
        raise ConfigError(f"{where}: must be finite, got {val!r}")
    if positive and x <= 0:
        raise ConfigError(f"{where}: must be > 0, got {val!r}")
    if nonneg and x < 0:
        raise ConfigError(f"{where}: must be >= 0, got {val!r}")
    return x


def as_vector(val: Any, where: str, size: int | None = None, *, positive: bool = False,
              nonneg: bool = False, broadcast: bool = True) -> np.ndarray:
    """A list of numbers (or one number broadcast to `size`) as a float array."""
    if isinstance(val, (int, float, str)) and not isinstance(val, bool) and broadcast and size:
        return np.full(size, as_float(val, where, positive=positive, nonneg=nonneg))
    if not isinstance(val, (list, tuple)):
        raise ConfigError(f"{where}: expected a list of numbers, got {type(val).__name__} ({val!r})")
    out = np.array([as_float(v, f"{where}[{i}]", positive=positive, nonneg=nonneg)
                    for i, v in enumerate(val)])
    if size is not None and out.size != size:
        raise ConfigError(f"{where}: expected {size} values, got {out.size}")
    return out


def as_matrix(val: Any, where: str, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    if not isinstance(val, (list, tuple)) or not val:
        raise ConfigError(f"{where}: expected a list of rows, got {val!r}")
    rows_ = [as_vector(r, f"{where}[{i}]", broadcast=False) for i, r in enumerate(val)]
    widths = {r.size for r in rows_}
    if len(widths) != 1:
        raise ConfigError(f"{where}: rows have different lengths {sorted(widths)}")
    mat = np.vstack(rows_)
    if rows is not None and mat.shape[0] != rows:
        raise ConfigError(f"{where}: expected {rows} rows, got {mat.shape[0]}")
    if cols is not None and mat.shape[1] != cols:
        raise ConfigError(f"{where}: expected {cols} columns, got {mat.shape[1]}")
    return mat


def gain(val: Any, where: str, size: int, *, positive: bool = True) -> np.ndarray:
    """A gain given as a scalar (times identity) or as a diagonal list."""
    return as_vector(val, where, size, positive=positive, nonneg=not positive)


def no_extra_keys(cfg: dict, known: set[str], where: str) -> None:
    extra = set(cfg) - known
    if extra:
        raise ConfigError(f"{where}: unknown key(s) {sorted(extra)} (known: {sorted(known)})")

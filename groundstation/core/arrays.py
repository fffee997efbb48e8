"""Small array helpers for the per-tick hot paths (pure numpy)."""

from __future__ import annotations

import numpy as np


def nan_to_num(x: np.ndarray) -> np.ndarray:
    """``numpy.nan_to_num(x)`` (NaN -> 0, +-inf -> +-largest float; a new array), without its overhead when every
    value is finite (the usual case, every tick)."""
    x = np.asanyarray(x)
    return x.copy() if np.isfinite(x).all() else np.nan_to_num(x)

"""The PX4 SITL recordings shipped with the tests (``tests/data/px4_sitl``, see its README)."""

from __future__ import annotations

import csv
from functools import cache
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data" / "px4_sitl"


@cache
def load(name: str) -> dict[str, np.ndarray]:
    """The columns of one CSV recording: floats (NaN where empty), or strings for a column that is not numeric."""
    with (DATA / name).open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        try:
            out[key] = np.array([float(v) if v != "" else np.nan for v in values])
        except ValueError:
            out[key] = np.array(values)
    return out

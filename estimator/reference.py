"""The optical reference (the TRV's track-geometry system) as the estimate sees it."""

from __future__ import annotations

import numpy as np


def reference_level(left_mm: np.ndarray, right_mm: np.ndarray) -> np.ndarray:
    """The mean longitudinal level (L + R) / 2 [mm]: what the summed wheel
    forces of both rails measure (METHOD.md)."""
    return 0.5 * (np.asarray(left_mm, dtype=np.float64) + np.asarray(right_mm, dtype=np.float64))

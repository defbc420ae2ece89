"""Ground heights on a grid: the one step-and-height routine the planner's obstacles and the
geometric backend's costs share."""

from __future__ import annotations

import numpy as np


def around(ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and the highest ground of each cell and its eight neighbours (rows x cols;
    a NaN cell, no ground, is left out; NaN where none of the nine has ground).  A step is
    ``max(high - ground, ground - low)``, a slope or a step across a cell ``high - low``."""
    h, w = ground.shape
    padded = np.pad(np.asarray(ground, np.float64), 1, constant_values=np.nan)
    nine = np.array([padded[i:i + h, j:j + w] for i in range(3) for j in range(3)])
    return np.fmin.reduce(nine), np.fmax.reduce(nine)

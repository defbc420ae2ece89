"""The Foxglove mapping's layout of a costmap (what ``rca view`` and ``rca export
foxglove`` write)."""

from __future__ import annotations

import numpy as np

from services.view.mapping import grid_layers
from shared import messages as m


def test_a_costmap_grid_carries_cost_and_confidence_interleaved_per_cell():
    cost = np.array([[0.1, 0.2], [0.3, np.nan]], np.float32)
    confidence = np.array([[0.9, 0.8], [0.7, np.nan]], np.float32)
    cm = m.Costmap(header=m.Header(stamp=1), resolution=0.1, origin_x=0.0, origin_y=0.0,
                   cost=cost, backend="rca", confidence=confidence)
    names, data = grid_layers(cm)
    assert names == ["cost", "confidence"]
    cells = np.frombuffer(data, "<f4").reshape(2, 2, 2)
    np.testing.assert_array_equal(cells[..., 0], cost)
    np.testing.assert_array_equal(cells[..., 1], confidence)
    names, data = grid_layers(cm.model_copy(update={"confidence": None}))
    assert names == ["cost"] and np.frombuffer(data, "<f4").size == 4

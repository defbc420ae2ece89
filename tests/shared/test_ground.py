"""The step-and-height routine the planner and the geometric backend share."""

from __future__ import annotations

import numpy as np

from shared.ground import around


def test_the_lowest_and_highest_ground_around_each_cell_leave_out_cells_without_ground():
    nan = np.nan
    ground = np.array([[0.00, 0.00, 0.12],     # a 12 cm curb top at the right
                       [0.00, nan, 0.12],
                       [nan, nan, nan]])
    low, high = around(ground)
    np.testing.assert_array_equal(low, [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.12]])
    np.testing.assert_array_equal(high, [[0.0, 0.12, 0.12], [0.0, 0.12, 0.12],
                                         [0.0, 0.12, 0.12]])
    lone = np.full((3, 3), nan)
    lone[0, 0] = 0.3
    low, high = around(lone)
    assert np.isnan(low[2, 2]) and np.isnan(high[2, 2])    # none of its nine has ground
    assert low[1, 1] == high[1, 1] == 0.3

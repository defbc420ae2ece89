"""``rca eval``: the paper's closed-loop experiment in simulation (scenes x backends x runs).

Each run drives a scenario's goals with the stack's own cores in lock-step
(``services.stack.closed_loop.drive``: sim -> estimator -> terrain -> planner),
deterministic for its seed, or through the real processes (``--transport
zenoh``).  Per run: PMI per axis (``shared.comfort``), success, time, path length
over the straight line, clearance to obstacles, terrain shares, peak commanded
acceleration and jerk.  Nothing is tuned here: the models and the planner come
as they are.

The package, by job:

- ``runs``: one run (lock-step or through the real processes) and what it measured;
- ``statistics``: means per scene and backend, paired bootstrap intervals, the bars;
- ``figures``: trajectories from above and the PMI bars;
- ``report``: ``runs.csv``, ``results.json`` and ``report.md``;
- ``study``: the human study's videos key and its Spearman table;
- ``video``: a run's video (the front camera, the costs, a top-down inset, the PMI);
- ``command``: ``rca eval``.
"""

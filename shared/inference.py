"""onnxruntime sessions as the stack runs them (the terrain service, the learner on the
vehicle, the benches)."""

from __future__ import annotations


def session_options(threads: int, spinning: bool = False):
    """How the terrain service runs a model: ``threads`` intra-op threads that sleep between
    calls (``spinning=False``) and every graph optimisation.

    onnxruntime's default keeps its intra-op threads spinning after a call for the next one;
    between camera frames that burns a core the simulator, the planner or the rest of the
    vehicle needs, and buys nothing at 10 calls a second (python -m bench.model)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    # all graph optimisations (onnxruntime's default, said here): the layout ones halve a
    # serving call of the shipped models, 1.3 -> 0.6 ms (python -m bench.model)
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return opts

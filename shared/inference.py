"""onnxruntime sessions as the stack runs them (the terrain service, the learner on the
vehicle, the benches): their options, and the execution providers they run on."""

from __future__ import annotations

import logging

log = logging.getLogger("rca.inference")

CPU = "CPUExecutionProvider"


def check_providers(names: list[str]) -> list[str]:
    """A config's ``providers``, checked: each an execution provider onnxruntime knows (built
    into this one or not: ``CUDAExecutionProvider`` is a valid wish on a CPU build), no
    repeats, at least one."""
    import onnxruntime as ort

    known = ort.get_all_providers()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"{', '.join(map(repr, unknown))}: not an onnxruntime execution "
                         f"provider (one of {', '.join(known)})")
    if not names or len(set(names)) != len(names):
        raise ValueError("give each provider once, at least one (CPUExecutionProvider)")
    return names


def open_session(model, threads: int, providers: list[str] | tuple[str, ...], what: str):
    """An InferenceSession of ``model`` (a path or the bytes) on the first of ``providers``
    this onnxruntime has, the CPU behind them.  A provider it lacks is said in one line and
    skipped; the providers the session took are logged, so the log says where a model runs
    (onnxruntime itself falls back to the CPU where a GPU provider cannot start)."""
    import onnxruntime as ort

    have = ort.get_available_providers()
    usable = [p for p in providers if p in have]
    missing = [p for p in providers if p not in have]
    if CPU not in usable:
        usable.append(CPU)
    if missing:
        log.warning("%s: %s not in this onnxruntime (it has %s); running on %s", what,
                    ", ".join(missing), ", ".join(have), usable[0])
    session = ort.InferenceSession(model, session_options(threads), providers=usable)
    taken = session.get_providers()
    log.info("%s runs on %s", what, ", ".join(taken))
    if taken[0] != providers[0] and providers[0] in have:
        log.warning("%s: asked for %s, which did not start; running on %s", what,
                    providers[0], taken[0])
    return session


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

"""Where ``rca eval`` and ``rca dataset build`` run their units of work: a process pool on
this machine, or a Dask distributed cluster (``--cluster ADDRESS``, ``--cluster local``).

Dask rather than Ray: it is pure Python and small (``pip install .[cluster]``), a lab
starts it with two commands (``dask scheduler`` on one machine, ``dask worker
tcp://HOST:8786`` on each of the others), and its ``ClientExecutor`` is a
``concurrent.futures.Executor``, so the work units are the same functions the process
pool runs and their results come back as data.

The workers read the code, models, configs and scenarios from a **shared path**: each
runs in a checkout of the same commit at the same place (or on a shared file system).
:func:`check_workers` asks every worker for the files a run needs before any work is
sent, and refuses with the files a worker lacks or holds in another version.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from pathlib import Path

RETRIES = 1        # a unit that fails on the cluster is run once more, then reported
#: the Dask settings of this stack's clusters (why: the file says)
DASK_CONFIG = Path(__file__).resolve().parents[1] / "config" / "dask"


class ClusterError(RuntimeError):
    """The cluster cannot run the work: the message says why (what a worker lacks)."""


def _digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _files_here(paths: list[str]) -> dict[str, str | None]:
    """On a worker: each file's sha256 under its working directory, None where missing."""
    return {p: _digest(p) if Path(p).is_file() else None for p in paths}


def check_workers(client, paths: list[str]) -> int:
    """Every worker holds every file of ``paths`` as this machine does (same sha256, same
    relative place); returns the number of workers.  A worker that lacks one, or holds
    another version, is named with the files."""
    want = {p: _digest(p) for p in paths}
    found = client.run(_files_here, list(want))
    if not found:
        raise ClusterError("the cluster has no workers")
    problems = []
    for worker, files in sorted(found.items()):
        missing = [p for p, d in files.items() if d is None]
        other = [p for p, d in files.items() if d is not None and d != want[p]]
        if missing:
            problems.append(f"{worker} lacks {', '.join(missing)}")
        if other:
            problems.append(f"{worker} has another version of {', '.join(other)}")
    if problems:
        raise ClusterError("the workers read models, configs and scenarios from a shared path "
                           "(a checkout of the same commit in the same place): "
                           + "; ".join(problems))
    return len(found)


def _dotted(tree: dict, prefix: str = "") -> dict:
    """A nested config as dotted keys to its leaves (an empty mapping is a leaf), which
    ``dask.config.set`` sets one by one instead of replacing whole sections."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out.update(_dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


@contextlib.contextmanager
def executor(cluster: str | None, jobs: int, needs: Sequence[str] = ()) -> Iterator[Executor]:
    """A process pool of ``jobs`` fresh interpreters here (``cluster`` None), a local Dask
    cluster of ``jobs`` single-threaded worker processes (``"local"``), or the Dask
    scheduler at ``cluster``.  On a cluster, ``needs`` (files the work reads) are checked on
    every worker first, and each unit is retried once.

    The pool spawns: a process forked from one with threads (a Zenoh session's, a test
    runner's) can inherit a lock another thread held, and a pool of those hung a test run."""
    if cluster is None:
        import multiprocessing
        with ProcessPoolExecutor(max(1, jobs), mp_context=multiprocessing.get_context("spawn")) \
                as pool:
            yield pool
        return
    try:
        from distributed import Client, LocalCluster
    except ModuleNotFoundError:
        raise ClusterError("--cluster needs Dask distributed: pip install '.[cluster]'") \
            from None
    import dask

    with contextlib.ExitStack() as stack:
        if cluster == "local":
            stack.enter_context(dask.config.set(_dotted(
                dask.config.collect([str(DASK_CONFIG)], env={}))))
            local = stack.enter_context(LocalCluster(
                n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                dashboard_address=None, local_directory=os.environ.get("TMPDIR")))
            client = stack.enter_context(Client(local))
        else:
            try:
                client = stack.enter_context(Client(cluster, timeout=30))
            except OSError as exc:
                raise ClusterError(f"no Dask scheduler at {cluster}: {exc}") from None
        check_workers(client, sorted({str(p) for p in needs}))
        pool = client.get_executor(retries=RETRIES, pure=False)
        try:
            yield pool
        except BaseException:          # Ctrl-C or a failed unit: the cluster's work stops
            pool.shutdown(wait=False)   # cancels every future it handed out
            raise

"""``--cluster``: the evaluation and the dataset build on a Dask distributed cluster give
what the process pool gives, and a worker without the files is named."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration   # a local cluster's worker processes
pytest.importorskip("distributed")
ROOT = Path(__file__).resolve().parents[2]


def test_eval_on_a_local_cluster_gives_the_pools_runs(tmp_path):
    """As a user runs them, each ``rca eval`` its own process."""
    common = [sys.executable, "-m", "services.cli", "eval", "--quick", "--backends",
              "geometric", "roughness", "--limit", "12", "--jobs", "2"]
    for out, extra in (("pool", []), ("cluster", ["--cluster", "local"])):
        done = subprocess.run([*common, *extra, "--out", str(tmp_path / out)], cwd=ROOT,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout + done.stderr
    pool, cluster = ((tmp_path / d / "runs.csv").read_text() for d in ("pool", "cluster"))
    assert pool == cluster and pool.count("\n") == 3            # a header and two runs
    # the report, but for its Speed section: the wall time of this machine, not the runs'
    pool_report, cluster_report = ((tmp_path / d / "report.md").read_text().split("## Speed")
                                   for d in ("pool", "cluster"))
    assert len(pool_report) == len(cluster_report) == 2
    assert pool_report[0] == cluster_report[0]


def test_a_worker_without_the_files_is_named_before_any_work(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    from shared.parallel import ClusterError, check_workers

    monkeypatch.chdir(ROOT)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        assert check_workers(client, ["models/rca.onnx"]) == 1
        client.run(os.chdir, str(tmp_path))           # a worker elsewhere: no checkout there
        with pytest.raises(ClusterError, match=r"tcp://.* lacks models/rca\.onnx"):
            check_workers(client, ["models/rca.onnx", "config/wheelchair.toml"])

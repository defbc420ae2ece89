"""CAP_IPC_LOCK made effective where it is permitted, as the kernel reports it."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from shared.capabilities import CAP_IPC_LOCK, ipc_lock


def effective_in_proc(status: str) -> bool:
    line = next(x for x in status.splitlines() if x.startswith("CapEff:"))
    return bool(int(line.split()[1], 16) >> CAP_IPC_LOCK & 1)


def test_what_it_says_is_what_the_kernel_has():
    said = ipc_lock()
    assert said in ("effective", "not permitted")
    assert (said == "effective") == effective_in_proc(open("/proc/self/status").read())


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop to another user")
def test_a_user_not_given_it_goes_on_without():
    code = ("import os; from shared.capabilities import ipc_lock; os.setgid(65534); "
            "os.setuid(65534); print(ipc_lock()); print(open('/proc/self/status').read())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=os.path.dirname(os.path.dirname(os.path.dirname(
                             os.path.abspath(__file__))))).stdout
    said, status = out.split("\n", 1)
    assert said == "not permitted" and not effective_in_proc(status)

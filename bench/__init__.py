"""Benchmarks: ``make bench`` runs each module; each prints its numbers and a baseline."""

import os


def pin_one_core() -> None:
    """Run this process (all its threads) on one core: the figure "on one core" means that."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

"""A fingerprint of every message of a few lock-step runs: a speed-up that changes nothing
prints the same fingerprints before and after (issue 48: nothing changes but the speed).

    python -m scripts.fingerprint            # nine runs over every kind of ground, ~50 s

Each run is one of ``RUNS`` (scenario, backend, sim seconds) with seed 0, the built-in
config, the shipped models; its fingerprint is the sha256 of every message the run put on
the loop (key and encoded bytes, images included), in order.  Compare two checkouts by
running it in each.
"""

from __future__ import annotations

import hashlib
import time

from services.sim import scenario as scenarios
from services.stack.closed_loop import drive
from shared.codec import encode

RUNS = (("scene5_gravel", "rca", 40), ("scene1_curb_ramp", "geometric", 25),
        ("scene2_tactile", "semantic", 20), ("scene4_grass_shortcut_b", "rca", 20),
        ("scenarios/within/within_slabs.toml", "roughness", 15),
        ("scenarios/within/within_asphalt.toml", "rca", 15),
        ("scenarios/within/within_pavers.toml", "semantic-comfort", 15),
        ("setts_bypass", "rca", 15), ("mulch_bypass", "geometric", 15))


def fingerprint(scenario: str, backend: str, limit_s: float) -> str:
    digest = hashlib.sha256()

    def sink(key, msg):
        digest.update(key.encode())
        digest.update(encode(msg))

    drive(scenarios.load(scenario), backend, seed=0, limit_s=limit_s, sink=sink)
    return digest.hexdigest()[:16]


def main() -> None:
    t0 = time.perf_counter()
    every = hashlib.sha256()
    for scenario, backend, limit_s in RUNS:
        print_ = fingerprint(scenario, backend, limit_s)
        every.update(print_.encode())
        print(f"{scenario.rsplit('/', 1)[-1]:28s} {backend:18s} {limit_s:4.0f} s  {print_}",
              flush=True)
    print(f"{'all':28s} {'':18s} {'':6s}  {every.hexdigest()[:16]}  "
          f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

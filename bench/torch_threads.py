"""torch's OpenMP threads spinning or asleep between parallel regions (``OMP_WAIT_POLICY``).

Spinning trains faster on a machine of its own and slower beside other work: ``rca train``
keeps torch's default, and ``OMP_WAIT_POLICY=PASSIVE rca train ...`` is for training on a
machine that is busy with something else (docs/training.md).

Each row runs in a fresh process (libgomp reads the policy when torch loads), 2 threads:

- **between calls**: the head learner's kind of work, a small matmul, then 20 ms of the
  caller's own (asleep), 100 times: CPU per cycle;
- **training**: steps of the cost network (``CostNet``, batch 64, Adam), alone and with a
  busy process beside it (another service, another test): steps per second.

PASSIVE against the default (libgomp spins), same run.

    python -m bench.torch_threads [--steps 100]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

CHILD = r"""
import os, resource, sys, time
import torch
from learning.nets import CostNet

torch.set_num_threads(2)
torch.manual_seed(0)
what, steps = sys.argv[1], int(sys.argv[2])

def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

if what == "between":
    x, w = torch.randn(256, 192), torch.randn(192, 64)
    for _ in range(20):
        x @ w
    c0 = cpu()
    for _ in range(100):
        for _ in range(5):
            (x @ w).relu().sum()
        time.sleep(0.02)
    print(f"{(cpu() - c0) * 10:.2f}")          # ms of CPU per cycle
else:
    net = CostNet()
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    x, y = torch.rand(64, 3, 64, 64), torch.rand(64, 387)
    def step():
        spectrum, cost = net(x)
        loss = torch.nn.functional.mse_loss(spectrum, y) + cost.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    for _ in range(3):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    print(f"{steps / (time.perf_counter() - t0):.2f}")   # steps per second
"""

BUSY = "while True: pass"


def child(policy: str | None, what: str, steps: int) -> float:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy:
        env["OMP_WAIT_POLICY"] = policy
    # -c: nothing of ours is imported before torch, so the policy is the one given here
    out = subprocess.run([sys.executable, "-c", CHILD, what, str(steps)], env=env,
                         check=True, capture_output=True, text=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return float(out.stdout.split()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    policies = (("default (spinning)", None), ("PASSIVE", "PASSIVE"))
    between = {name: child(p, "between", 0) for name, p in policies}
    alone = {name: child(p, "train", args.steps) for name, p in policies}
    busy = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        beside = {name: child(p, "train", args.steps) for name, p in policies}
    finally:
        busy.kill()
        busy.wait()
    print("| 2 threads | default (spinning) | PASSIVE | default / PASSIVE |")
    print("|---|---|---|---|")
    d, p = policies[0][0], policies[1][0]
    print(f"| between calls: ms of CPU per 20 ms cycle | {between[d]:.2f} | {between[p]:.2f} | "
          f"{between[d] / between[p]:.2f} |")
    print(f"| training steps/s, alone | {alone[d]:.2f} | {alone[p]:.2f} | "
          f"{alone[d] / alone[p]:.2f} |")
    print(f"| training steps/s, a busy process beside | {beside[d]:.2f} | {beside[p]:.2f} | "
          f"{beside[d] / beside[p]:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A process supervisor: start the stack's services, restart the ones that crash (up to a
limit), stop them all in reverse order.  No threads: the caller's loop calls ``poll``."""

from __future__ import annotations

import signal
import subprocess
import time
from dataclasses import dataclass, field


@dataclass
class Spec:
    name: str
    argv: list[str]


@dataclass
class Child:
    spec: Spec
    proc: subprocess.Popen | None = None
    restarts: int = 0
    exits: list[int] = field(default_factory=list)
    gave_up: bool = False


class Supervisor:
    def __init__(self, specs: list[Spec], max_restarts: int = 3, log=print, **popen):
        self.children = {s.name: Child(s) for s in specs}
        self.max_restarts = max_restarts
        self.log = log
        self.popen = popen
        self.stopping = False

    def start(self, *names: str) -> None:
        for name in names or list(self.children):
            child = self.children[name]
            if child.proc is None or child.proc.poll() is not None:
                child.proc = subprocess.Popen(child.spec.argv, **self.popen)

    def running(self, name: str) -> bool:
        p = self.children[name].proc
        return p is not None and p.poll() is None

    def poll(self) -> list[str]:
        """Notice exited children: restart them (within the limit); returns what happened."""
        events: list[str] = []
        if self.stopping:
            return events
        for name, child in self.children.items():
            if child.proc is None or child.gave_up or child.proc.poll() is None:
                continue
            code = child.proc.returncode
            child.exits.append(code)
            if child.restarts >= self.max_restarts:
                child.gave_up = True
                events.append(f"{name} exited ({code}); {child.restarts} restarts already, "
                              f"giving up")
            else:
                child.restarts += 1
                child.proc = subprocess.Popen(child.spec.argv, **self.popen)
                events.append(f"{name} exited ({code}); restarted "
                              f"({child.restarts}/{self.max_restarts})")
        for e in events:
            self.log(e)
        return events

    def stop(self, order: list[str] | None = None, timeout: float = 10.0) -> dict[str, int]:
        """SIGTERM each child (``order``, default: the reverse of the start order), wait
        ``timeout`` for each, SIGKILL what is left; returns the exit codes."""
        self.stopping = True
        names = order or list(reversed(list(self.children)))
        codes: dict[str, int] = {}
        for name in names:
            p = self.children[name].proc
            if p is None:
                continue
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout
            while p.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            if p.poll() is None:
                self.log(f"{name} did not stop in {timeout:.0f} s: killed")
                p.kill()
                p.wait()
            codes[name] = p.returncode
        return codes

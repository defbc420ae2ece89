"""A whole stack for end-to-end tests: ``rca up`` as a child process on a loopback router,
and the test's own view of the bus."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from fixtures.loopback import stack_pids
from services.stack.watch import RunWatch, watch_on
from shared.bus import Bus
from tests.conftest import loopback_config, wait_until

__all__ = ["Up", "Watch", "stack_pids"]

SCENE = str(Path(__file__).parent / "data" / "short_drive.toml")
ROOT = Path(__file__).parents[1]


class Up:
    """``rca up`` on the short scene as a child process, with the test's own view of the bus;
    whatever happens, it is stopped at the end."""

    def __init__(self, tmp_path, endpoint, *extra, scene: str = SCENE, timeout: int = 120,
                 certs: str | None = None):
        self.log_path = tmp_path / "up.log"
        self.endpoint, self.certs = endpoint, certs
        if certs:
            extra = (*extra, "--secure", certs)
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "up", "--scenario", scene, "--router",
             endpoint, "--timeout", str(timeout), *extra],
            stdout=self._log, stderr=subprocess.STDOUT, cwd=ROOT)
        self.watch = None

    def log(self) -> str:
        return self.log_path.read_text()

    def __enter__(self):
        assert wait_until(lambda: "the stack is up" in self.log(), 60), self.log()
        self.watch = Watch(self.endpoint, self.certs)
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self.proc.wait(timeout=30)
        if self.watch:
            self.watch.close()
        self._log.close()


class Watch:
    """The test's own view of the bus (on the secure bus: as the ``viewer``): the run
    watcher, keeping the costmaps, statuses, commands and ground truth it saw whole."""

    def __init__(self, endpoint, certs: str | None = None):
        cfg = loopback_config(connect=endpoint, mode="client")
        cfg.zenoh.certs = certs
        self.bus = Bus(cfg, "test-watch", stats=False, wait_s=20, identity="viewer")
        self.run = RunWatch(ride=False, keep=("terrain/costmap", "planner/status", "cmd_vel",
                                              "sim/ground_truth"))
        self.costmaps, self.status, self.cmds, self.truth = (
            self.run.kept[k] for k in ("terrain/costmap", "planner/status", "cmd_vel",
                                       "sim/ground_truth"))
        watch_on(self.bus, self.run)

    def driving(self):
        return any(s.state == "driving" for s in self.status[-5:])

    def close(self):
        self.bus.close()

"""A day on the vehicle, compressed: the whole stack on the secure bus with recording, goals
back and forth, a random service killed (SIGKILL) every ``--kill-every`` seconds (each of the
four once a round, in a random order), and the estop engaged and released once half-way
(between two kills).

    python -m bench.soak [--minutes 30] [--kill-every 90] [--scenario scene5_gravel]
                         [--seed 0] [--json FILE]

``rca up --secure --record`` runs on a router of its own (certificates made for the run);
this process watches as the ``viewer``, sends the goals and the estop as the ``user`` and
asks the base and the recorder as the ``operator`` would.  The goals are the scenario's
start and its first goal, in turn; a planner that was restarted has forgotten the goal, and
is sent it again.  At the end it prints:

- per service: restarts, and for each kill the seconds until its output was back (the
  recorder: its stats) and the seconds of sim time the chair stood (neither moving nor
  turning) from the kill until the planner drove again after it;
- per service: each process's resident memory, its largest in the second minute of its life
  against its largest in its last minute (or the run's), for the processes that lived two
  minutes: a peak against a peak, where one sample reads low at a moment with an empty
  queue;
- the recording: its parts, whether each reads back, and the gaps in it (sim time without
  ground truth), each beside the kill it follows;
- goals reached, and what the base and the planner said to the estop;
- how ``rca up`` stopped on SIGINT at the end: its exit code, and whether every process
  went (the recording's last part then ends cleanly).

``--json FILE`` writes the same as JSON (the suite's short soak reads it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path

from fixtures.loopback import stack_pids
from shared import geometry
from shared import messages as m
from shared.bus import Bus, RequestError
from shared.config import load_config

RCA = [sys.executable, "-m", "services.cli"]
KILLED = ("planner", "terrain", "estimator", "recorder")
OUTPUT = {"planner": "cmd_vel", "terrain": "terrain/costmap", "estimator": "state",
          "recorder": "stats/recorder"}
WATCHED = ("cmd_vel", "terrain/costmap", "state", "stats/*", "planner/status",
           "sim/ground_truth")
STILL = 0.05          # m/s: the chair stands, when it turns slower than
TURNING = 0.05        # rad/s
GAP_S = 0.1           # s of sim time without ground truth in the recording: a gap (50 Hz)
MEMORY_EVERY_S = 5.0  # s between samples of every process's resident memory


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Eyes:
    """What the soak sees on the bus: the wall time of every message per key (the recovery
    after a kill is wall-clock), the planner's statuses, the chair's ground truth."""

    def __init__(self, cfg):
        self.bus = Bus(cfg, "soak-viewer", stats=False, wait_s=30, identity="viewer")
        self.lock = threading.Lock()
        self.arrived: dict[str, list[float]] = {}
        self.status: list[tuple[float, int, str, str]] = []      # wall, stamp, state, reason
        self.truth: list[tuple[int, float, float, float]] = []   # stamp, x, y, yaw
        for key in WATCHED:
            self.bus.subscribe(key, partial(self._on, key))

    def _on(self, key: str, msg) -> None:
        now = time.monotonic()
        with self.lock:
            name = f"stats/{msg.service}" if key == "stats/*" else key
            self.arrived.setdefault(name, []).append(now)
            if key == "planner/status":
                self.status.append((now, msg.header.stamp, msg.state, msg.reason))
            elif key == "sim/ground_truth":
                p = msg.pose.position
                self.truth.append((msg.header.stamp, p.x, p.y,
                                   geometry.yaw_of(msg.pose.orientation.as_array())))

    def since(self, key: str, t: float) -> int:
        with self.lock:
            return sum(1 for a in self.arrived.get(key, ()) if a >= t)

    def now(self) -> int:
        with self.lock:
            return self.truth[-1][0] if self.truth else 0

    def where(self) -> tuple[float, float]:
        with self.lock:
            return self.truth[-1][1:3] if self.truth else (math.nan, math.nan)

    def last_status(self) -> tuple[float, int, str, str] | None:
        with self.lock:
            return self.status[-1] if self.status else None

    def speed(self) -> float:
        with self.lock:
            a, b = (self.truth[-11], self.truth[-1]) if len(self.truth) > 10 else (None, None)
        if a is None or b is None or b[0] <= a[0]:
            return 0.0
        return math.dist(a[1:3], b[1:3]) / ((b[0] - a[0]) * 1e-9)

    def close(self) -> None:
        self.bus.close()


def stood(truth: list[tuple[int, float, float, float]], t0: int, t1: int,
          estop: tuple[int, int] | None = None) -> float:
    """Seconds of sim time in [t0, t1) the chair stood (neither moving nor turning between
    samples), the estop's hold (``estop``: its engage and release stamps) not counted."""
    still = 0.0
    for a, b in zip(truth, truth[1:]):
        if not (t0 <= a[0] and b[0] <= t1 and b[0] > a[0]):
            continue
        if estop is not None and estop[0] <= a[0] <= estop[1]:
            continue
        dt = (b[0] - a[0]) * 1e-9
        turn = abs(math.atan2(math.sin(b[3] - a[3]), math.cos(b[3] - a[3])))
        if math.dist(a[1:3], b[1:3]) / dt < STILL and turn / dt < TURNING:
            still += dt
    return still


def recording_report(folder: Path, kills: list[dict]) -> dict:
    """Each part of the recording: whether it reads back (messages, invalid ones, a clean
    end); the gaps in its ground truth, each beside the kill before it."""
    from shared.mcapio import read, read_metadata

    parts, stamps = [], []
    for path in sorted(folder.glob("*.mcap")):
        n = invalid = 0
        for rec in read([path]):
            n += 1
            invalid += not rec.valid
            if rec.topic.endswith("/sim/ground_truth"):
                stamps.append(rec.publish_time)
        _, complete = read_metadata(path)
        parts.append({"file": path.name, "messages": n, "invalid": invalid,
                      "complete": complete})
    stamps.sort()
    gaps: list[dict] = []
    for a, b in zip(stamps, stamps[1:]):
        if (b - a) * 1e-9 > GAP_S:
            before = [k for k in kills if k["stamp"] <= b]
            gaps.append({"from_s": round(a * 1e-9, 2), "seconds": round((b - a) * 1e-9, 2),
                         "after kill of": before[-1]["service"] if before else None})
    covered = (stamps[-1] - stamps[0]) * 1e-9 if stamps else 0.0
    return {"parts": parts, "gaps": gaps, "covered_s": round(covered, 1),
            "missing_s": round(sum(g["seconds"] for g in gaps), 2)}


class Soak:
    def __init__(self, args, certs: Path, out: Path):
        self.args, self.certs, self.out = args, certs, out
        self.rng = random.Random(args.seed)
        from services.sim import scenario as scenarios
        scene = scenarios.load(args.scenario)
        self.legs = [tuple(scene.goals[0]), tuple(scene.start[:2])]
        self.endpoint = f"tls/127.0.0.1:{args.port}"     # the secure bus: TLS links
        self.cfg = load_config(env={})
        self.cfg.zenoh.mode, self.cfg.zenoh.connect = "client", [self.endpoint]
        self.cfg.zenoh.certs = str(certs)
        self.kills: list[dict] = []
        self.reached = 0
        self.estop: dict = {}
        self.memory: dict[int, dict] = {}         # pid: service, start, samples (age, MB)
        self.up_pid: int | None = None
        self._goal_i, self._goal_sent = 0, 0.0
        self._order: list[str] = []
        self.stopped: dict = {}

    # --- the run --------------------------------------------------------------------------

    def run(self) -> dict:
        a = self.args
        seconds = a.minutes * 60
        log = open(self.out / "up.log", "w")
        up = subprocess.Popen(
            [*RCA, "up", "--scenario", a.scenario, "--seed", str(a.seed), "--router",
             self.endpoint, "--secure", str(self.certs), "--record", str(self.out / "rec"),
             "--restarts", "1000", "--timeout", str(seconds + 300), "--duration",
             str(seconds + 600)], stdout=log, stderr=subprocess.STDOUT)
        self.up_pid = up.pid         # the supervisor and its monitor, a process of their own
        try:
            self._wait_up(up)
            with Bus(self.cfg, "soak-user", stats=False, wait_s=30, identity="user") as user:
                self.eyes = Eyes(self.cfg)
                try:
                    self._drive(user, seconds)
                finally:
                    self.eyes.close()
        finally:
            if up.poll() is None:           # SIGINT, as a user stops it
                up.send_signal(signal.SIGINT)
                try:
                    up.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    up.kill()
                    up.wait()
            log.close()
        text = (self.out / "up.log").read_text()
        self.stopped = {"rca up exit code": up.returncode,
                        "every process stopped": "every process stopped" in text,
                        "left running": sorted(stack_pids(self.endpoint))}
        return self.report()

    def _wait_up(self, up) -> None:
        t0 = time.monotonic()
        while "the stack is up" not in (self.out / "up.log").read_text():
            if up.poll() is not None or time.monotonic() - t0 > 120:
                raise RuntimeError("rca up did not come up:\n"
                                   + (self.out / "up.log").read_text()[-3000:])
            time.sleep(0.2)

    def _drive(self, user: Bus, seconds: float) -> None:
        goals, estops = user.publisher("goal", block=True), user.publisher("estop", block=True)
        t0 = time.monotonic()
        next_kill = t0 + self.args.kill_every
        estop_at = t0 + seconds / 2 + self.args.kill_every / 2      # half-way between kills
        while (now := time.monotonic()) - t0 < seconds:
            self._sample_memory(now - t0)
            self._goal(goals, now)
            self._recoveries()
            if now >= next_kill:
                self._kill(now - t0)
                next_kill += self.args.kill_every
            if now >= estop_at and not self.estop:
                self._estop(user, estops)
            time.sleep(0.1)
        deadline = time.monotonic() + 30              # the last kill's recovery
        while any("stood_s" not in k for k in self.kills) and time.monotonic() < deadline:
            self._recoveries()
            time.sleep(0.1)
        self._sample_memory(time.monotonic() - t0)

    def _goal(self, goals, now: float) -> None:
        """The current leg's goal: sent at the start, again to a planner that forgot it (it
        says "no goal" after a restart), and the next one once the chair is there."""
        last = self.eyes.last_status()
        if last is None or not self.eyes.truth:
            return
        _, _, state, reason = last
        gx, gy = self.legs[self._goal_i]
        x, y = self.eyes.where()
        if state == "goal_reached" and math.hypot(gx - x, gy - y) < 1.0:
            self.reached += 1
            self._goal_i = 1 - self._goal_i
            self._goal_sent = 0.0
        forgot = state == "idle" and reason == "no goal"
        if self._goal_sent == 0.0 or (forgot and now - self._goal_sent > 2.0):
            gx, gy = self.legs[self._goal_i]
            goals.put(m.Goal(header=m.Header(stamp=self.eyes.now(), frame_id="odom"),
                             point=m.Point2D(x=gx, y=gy)))
            self._goal_sent = now

    def _kill(self, at_s: float) -> None:
        """SIGKILL the next service of a random order of all four (each once a round)."""
        if not self._order:
            self._order = self.rng.sample(KILLED, len(KILLED))
        service = self._order.pop()
        pid = stack_pids(self.endpoint).get(service)
        if pid is None:
            return
        os.kill(pid, signal.SIGKILL)
        self.kills.append({"service": service, "at_s": round(at_s, 1), "pid": pid,
                           "wall": time.monotonic(), "stamp": self.eyes.now()})

    def _recoveries(self) -> None:
        """A kill is over when a new process of its service runs and its output is back; the
        chair stood for it the sim time it was still from the kill until the planner drove
        again after that."""
        pending = [k for k in self.kills if "stood_s" not in k]
        if not pending:
            return
        pids = stack_pids(self.endpoint)
        for k in pending:
            if "back_s" not in k:
                new = pids.get(k["service"])
                if new in (None, k["pid"]):
                    continue
                k.setdefault("new_at", time.monotonic())
                if self.eyes.since(OUTPUT[k["service"]], k["new_at"]) > 2:
                    k["back_s"] = round(time.monotonic() - k["wall"], 2)
                    k["back_stamp"] = self.eyes.now()
                continue
            with self.eyes.lock:
                driving = [st for _, st, state, _ in self.eyes.status
                           if state == "driving" and st >= k["back_stamp"]]
            if driving:
                k["stood_s"] = round(stood(self.eyes.truth, k["stamp"], driving[0],
                                           self.estop.get("stamps")), 2)

    def _estop(self, user: Bus, estops) -> None:
        """Engage, see the base confirm it and the chair stand; release; see it drive."""
        def base() -> bool | None:
            try:
                return user.request("base/estop", m.EStopQuery(header=m.Header(
                    stamp=self.eyes.now()))).engaged
            except RequestError:
                return None
        engaged = self.eyes.now()
        estops.put(m.EStop(header=m.Header(stamp=engaged), engaged=True, reason="soak"))
        t0 = time.monotonic()

        def planner() -> str | None:
            last = self.eyes.last_status()
            return last[3] if last else None
        while time.monotonic() - t0 < 10 and not (
                base() and self.eyes.speed() < STILL and planner() == "estop engaged"):
            time.sleep(0.1)
        self.estop = {"base says engaged": bool(base()), "planner says": planner(),
                      "at rest after s": round(time.monotonic() - t0, 2)}
        time.sleep(2.0)
        estops.put(m.EStop(header=m.Header(stamp=self.eyes.now()), engaged=False,
                           reason="soak"))
        t1 = time.monotonic()
        while time.monotonic() - t1 < 10 and base():
            time.sleep(0.1)
        self.estop["base says released"] = base() is False
        while time.monotonic() - t1 < 10 and self.eyes.speed() < STILL:
            time.sleep(0.1)                   # until it drives again: the hold ends there
        self.estop["stamps"] = (engaged, self.eyes.now())

    def _sample_memory(self, at_s: float) -> None:
        """Every process's resident memory, every few seconds, with its age."""
        if at_s - getattr(self, "_sampled", -10.0) < MEMORY_EVERY_S:
            return
        self._sampled = at_s
        pids = stack_pids(self.endpoint)
        if self.up_pid is not None:
            pids["rca up"] = self.up_pid
        for service, pid in pids.items():
            mb = rss_mb(pid)
            if mb is None:
                continue
            entry = self.memory.setdefault(pid, {"service": service, "start_s": at_s,
                                                 "samples": []})
            entry["samples"].append((at_s - entry["start_s"], mb))

    # --- the report -----------------------------------------------------------------------

    def report(self) -> dict:
        services: dict[str, dict] = {}
        for k in self.kills:
            s = services.setdefault(k["service"], {"kills": 0, "back_s": [], "stood_s": []})
            s["kills"] += 1
            s["back_s"].append(k.get("back_s"))
            s["stood_s"].append(k.get("stood_s"))
        memory: dict[str, list[dict]] = {}
        for pid, e in self.memory.items():
            lived = e["samples"][-1][0]
            second = max((mb for age, mb in e["samples"] if 60 <= age < 120), default=None)
            if lived < 120 or second is None:
                continue
            last = max(mb for age, mb in e["samples"] if age >= lived - 60)
            memory.setdefault(e["service"], []).append({
                "pid": pid, "lived_s": round(lived), "second_minute_mb": round(second, 1),
                "last_minute_mb": round(last, 1), "growth_mb": round(last - second, 1)})
        return {"minutes": self.args.minutes, "kill_every_s": self.args.kill_every,
                "goals_reached": self.reached, "estop": self.estop, "stop": self.stopped,
                "kills": [{k: v for k, v in kill.items()
                           if k not in ("wall", "new_at", "back_stamp")} for kill in self.kills],
                "services": services, "memory": memory,
                "recording": recording_report(self.out / "rec", self.kills)}


def print_report(r: dict) -> None:
    print(f"soak: {r['minutes']:g} min, a kill every {r['kill_every_s']:g} s, "
          f"{len(r['kills'])} kills, {r['goals_reached']} goals reached")
    print(f"  {'service':<10} {'kills':>5}  {'output back, s (mean / max)':<28} "
          f"{'chair stood, s (mean / max)'}")
    for name, s in sorted(r["services"].items()):
        back = [b for b in s["back_s"] if b is not None]
        still = [b for b in s["stood_s"] if b is not None]
        lost = s["kills"] - len(back)
        print(f"  {name:<10} {s['kills']:>5}  "
              + (f"{sum(back) / len(back):5.2f} / {max(back):5.2f}" if back else "  -  ")
              + (f" ({lost} not back)" if lost else "").ljust(16)
              + (f"{sum(still) / len(still):5.2f} / {max(still):5.2f}" if still else "  -"))
    print("  memory, MB (a process's peak in its second minute -> in its last; the largest "
          "growth):")
    for name, lives in sorted(r["memory"].items()):
        worst = max(lives, key=lambda e: e["growth_mb"])
        print(f"    {name:<10} {len(lives)} process(es) past two minutes; "
              f"{worst['second_minute_mb']:.0f} -> {worst['last_minute_mb']:.0f} "
              f"({worst['growth_mb']:+.1f}) over {worst['lived_s']} s")
    rec = r["recording"]
    print(f"  recording: {len(rec['parts'])} parts, {rec['covered_s']} s of sim time, "
          f"{rec['missing_s']} s missing; every part reads back: "
          f"{all(p['messages'] > 0 for p in rec['parts'])}, invalid messages "
          f"{sum(p['invalid'] for p in rec['parts'])}")
    for gap in rec["gaps"]:
        print(f"    gap of {gap['seconds']} s at {gap['from_s']} s, after the kill of "
              f"{gap['after kill of']}")
    print(f"  estop: {r['estop']}")
    print(f"  at the end (SIGINT): {r['stop']}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--kill-every", type=float, default=90.0, help="seconds between kills")
    parser.add_argument("--scenario", default="scene5_gravel")
    parser.add_argument("--seed", type=int, default=0, help="which services are killed, and "
                        "the sim's seed")
    parser.add_argument("--port", type=int, default=17650, help="the router's, on loopback")
    parser.add_argument("--json", help="write the report here too")
    parser.add_argument("--keep", help="a folder for the certificates, the log and the "
                        "recording (default: a temporary one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep or tmp)
        out.mkdir(parents=True, exist_ok=True)
        certs = out / "certs"
        subprocess.run([*RCA, "certs", "init", str(certs), "--sim", "--force"], check=True,
                       stdout=subprocess.DEVNULL)
        report = Soak(args, certs, out).run()
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    print_report(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())

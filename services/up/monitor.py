"""What ``rca up`` and ``rca status`` show: a pure core fed the stack's messages.

It keeps the newest stats per service, the terrain's backend and rate, the ride
comfort, and the run itself (where the chair is and has been: the run watcher,
``services.stack.watch``, without the ride's samples); ``line()`` is the one-line live
status, ``summary()`` the end of a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.recorder.core import disk_note
from services.stack.watch import RunWatch
from shared import messages as m
from shared.keys import topic
from shared.manifest import services
from shared.wiring import TIME_JUMP_NS

#: the services a status lists even while down, and the key whose rate says each works
SERVICES = tuple(s.name for s in services() if s.watched)
MAIN_KEY = {s.name: s.main_output for s in services()}
OTHER_KEY = {s.name: s.other_output for s in services() if s.other_output}
STALE_S = 3.0          # stats older than this (by the monitor's sensor clock) mean "down"
LAG_S = 3.0            # a service whose newest input stamp lags the stack's by more: degraded
SLOW = 0.5             # a main key below this fraction of its table rate: degraded


@dataclass
class StackMonitor:
    services: tuple[str, ...] = SERVICES
    stats: dict[str, m.Stats] = field(default_factory=dict)
    stats_at: dict[str, int] = field(default_factory=dict)
    backend: str = "?"
    costmaps: int = 0
    first_costmap: int | None = None
    last_costmap: int | None = None
    comfort: m.Comfort | None = None
    status: m.PlannerStatus | None = None
    run: RunWatch = field(default_factory=lambda: RunWatch(ride=False))
    now: int = 0                       # newest sensor stamp seen, ns
    stops: list = field(default_factory=list)   # [reason, start s, duration s] per stop
    starting: list = field(default_factory=list)   # the same, before the chair first drove
    _stopped_since: int | None = None
    _stop: list | None = None           # the stop under way, in stops or starting
    _driven: bool = False               # a "driving" status has been seen
    _status_at: int | None = None       # the stamp of the newest status taken
    _sensor_clock: bool = False        # a sensor-time key has set the clock

    def on(self, msg, key: str | None = None) -> None:
        """One message, with the table name of the key it came on where known.  Stats count
        under the service their key names (``stats/terrain``), whatever the payload says;
        once a sensor-time key (which the bus gates against its clock) has been seen, only
        those move the clock: stats are stamped by each service, and one bad stamp must
        not make every other service look behind."""
        stamp = msg.header.stamp
        if isinstance(msg, m.Stats):
            service = key.rpartition("/")[2] if key else msg.service
            self.stats[service] = msg
            self.stats_at[service] = stamp
            if not self._sensor_clock:
                self.now = max(self.now, stamp)
            return
        self.now = stamp if not self._sensor_clock else max(self.now, stamp)
        self._sensor_clock = True
        if isinstance(msg, m.Costmap):
            self.backend = msg.backend
            self.costmaps += 1
            self.first_costmap = self.first_costmap if self.first_costmap is not None else stamp
            self.last_costmap = stamp
        elif isinstance(msg, m.Comfort):
            self.comfort = msg
        elif isinstance(msg, m.GroundTruth):
            self.run.on_truth(msg)
        elif isinstance(msg, m.PlannerStatus):
            self._stop_episode(msg)
            self.status = msg
            self.run.on_status(msg)

    @property
    def curb(self) -> bool:
        return self.run.touched

    def _stop_episode(self, st: m.PlannerStatus) -> None:
        """A stop lasts from its first ``stopped`` status to the next status that is not
        (or that stops for another reason).  A status stamped a little before the newest
        one (by up to ``TIME_JUMP_NS``: a recording of a planner from before its outputs'
        stamps were kept in order) is out of order and skipped.  One stamped further back
        (the sensor clock started over: the sim restarted, a replay from the start) ends the
        stop where it was last seen: a duration is never taken across two clocks, so it is
        never negative.  Stops before the chair
        first drove are the stack starting (``starting``), not ``stops``."""
        stamp = st.header.stamp
        if self._status_at is not None and 0 < self._status_at - stamp <= TIME_JUMP_NS:
            return
        if self._stop is not None and self._stopped_since is not None:
            if stamp >= self._stopped_since:
                self._stop[2] = (stamp - self._stopped_since) * 1e-9
            if stamp < self._stopped_since or st.state != "stopped" or st.reason != self._stop[0]:
                self._stop = self._stopped_since = None
        if st.state == "stopped" and self._stop is None:
            self._stopped_since, self._stop = stamp, [st.reason, stamp * 1e-9, 0.0]
            (self.stops if self._driven else self.starting).append(self._stop)
        self._driven |= st.state == "driving"
        self._status_at = stamp

    def up(self, service: str, alive: set[str] | None = None) -> bool:
        if alive is not None:
            return service in alive
        at = self.stats_at.get(service)
        return at is not None and (self.now - at) * 1e-9 < STALE_S

    def main_key(self, service: str) -> str | None:
        """The key its rate is judged by: its main output, else (when its stats have never
        shown that key) its other output, where it has one."""
        key, other = MAIN_KEY.get(service), OTHER_KEY.get(service)
        st = self.stats.get(service)
        if other and st is not None and key not in st.keys and other in st.keys:
            return other
        return key

    def rate(self, service: str) -> float | None:
        st, key = self.stats.get(service), self.main_key(service)
        if st is None or key is None:
            return None
        ks = st.keys.get(key)
        return ks.rate_hz if ks else None

    def health(self, service: str, alive: set[str] | None = None) -> str:
        """``up``, ``DOWN`` (no token, or no stats), or ``DEGRADED (why)``: alive, but its main
        output below half its rate, or its newest input stamp far behind the stack's.  Its
        rate is judged once it has seen sensor time (a stats stamp): a terrain service that
        has had no image yet is waiting for the camera, not slow."""
        if not self.up(service, alive):
            return "DOWN"
        st = self.stats.get(service)
        if st is None:
            return "up"
        why = []
        key = self.main_key(service)
        if key is not None and st.header.stamp:
            expected = topic(key).rate_hz or 0.0
            rate = self.rate(service) or 0.0
            if rate < SLOW * expected:
                why.append(f"{key} {rate:.0f} Hz of {expected:.0f}")
        lag = (self.now - st.header.stamp) * 1e-9
        if st.header.stamp and lag > LAG_S:
            why.append(f"inputs {lag:.0f} s behind")
        return f"DEGRADED ({', '.join(why)})" if why else "up"

    def line(self, alive: set[str] | None = None, goal: tuple[float, float] | None = None
             ) -> str:
        parts = [f"t {self.now * 1e-9:6.1f} s"]
        for s in self.services:
            r = self.rate(s)
            note = disk_note(self.stats[s].counters) if s == "recorder" and s in self.stats \
                else ""
            parts.append(f"{s} {self.health(s, alive)}" + (f" {r:.0f} Hz" if r else "")
                         + (f" ({note})" if note else ""))
        ter = self.stats.get("terrain")
        lat = f" p99 {ter.latency_p99_ms:.0f} ms" if ter and ter.latency_p99_ms else ""
        if self.costmaps:
            parts.append(f"terrain {self.backend}{lat}")
        if self.comfort:
            w = self.comfort.window
            parts.append(f"PMI z {w.z:.2f} roll {w.roll:.2f} pitch {w.pitch:.2f}")
        if goal and self.run.truth:
            p = self.run.truth.pose.position
            parts.append(f"goal {math.hypot(goal[0] - p.x, goal[1] - p.y):.1f} m")
        if self.status:
            parts.append(self.status.state)
        return " | ".join(parts)

    def summary(self, reached: bool, t_goal: float | None, sim_speed: float | None = None
                ) -> list[str]:
        """The run in a few lines.  ``sim_speed``: the sim's real-time factor, where a sim
        ran; above 1, stops for stale data are most likely the stack falling behind it."""
        out = [f"goal {'reached' if reached else 'NOT reached'}"
               + (f" after {t_goal:.1f} s of sim time" if reached and t_goal else "")
               + ("; a curb was touched" if self.curb else ""),
               f"backend {self.backend}: {self.costmaps} costmaps"]
        if self.comfort:
            s = self.comfort.session
            out.append(f"ride comfort, session PMI: z {s.z:.2f}  roll {s.roll:.2f}  "
                       f"pitch {s.pitch:.2f}  yaw {s.yaw:.2f}")
        for label, episodes in (("before the first drive", self.starting),
                                ("stops", self.stops)):
            if episodes:
                by: dict[str, list[float]] = {}
                for reason, _, seconds in episodes:
                    by.setdefault(reason or "?", []).append(seconds)
                out.append(f"{label}: " + "; ".join(f"{r} {len(d)}x {sum(d):.2f} s"
                                                    for r, d in by.items()))
        if (learner := self.stats.get("adapt")) is not None and learner.counters:
            c = learner.counters
            pairs, models = c.get("pairs", 0), c.get("exports", 0)
            out.append(f"learnt on the vehicle: {pairs} patch{'es' * (pairs != 1)}, "
                       f"{models} model{'s' * (models != 1)}"
                       + ("" if models else " (the first comes once [adapt] "
                          "min_pairs patches are learnt and export_every_s has passed; a "
                          "patch is learnt 15 s after it was seen, once the wheels felt it)"))
        late = sum(r in ("state stale", "costmap stale") for r, _, _ in self.stops)
        if late and sim_speed is not None and sim_speed > 1:
            out.append(f"{late} stops for stale data at --speed {sim_speed:g}: the stack most "
                       "likely fell behind the sim; a lower --speed keeps it in step")
        return out

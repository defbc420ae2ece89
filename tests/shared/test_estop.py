"""The estop latch: an engage always holds; a release only when fresh and in order."""

from __future__ import annotations

from shared import messages as m
from shared.estop import EStopLatch

S = 1_000_000_000


def estop(stamp: int, engaged: bool) -> m.EStop:
    return m.EStop(header=m.Header(stamp=stamp), engaged=engaged)


def test_a_fresh_release_newer_than_the_engage_releases():
    latch = EStopLatch(1.0)
    assert latch.on(estop(10 * S, True), now_ns=10 * S) and latch.engaged
    assert latch.on(estop(12 * S, False), now_ns=12 * S) and not latch.engaged


def test_a_replayed_or_stale_release_is_refused_and_the_latch_holds():
    latch = EStopLatch(1.0)
    latch.on(estop(10 * S, True), now_ns=10 * S)
    assert not latch.on(estop(9 * S, False), now_ns=9 * S)      # older than the engage
    assert not latch.on(estop(11 * S, False), now_ns=20 * S)    # 9 s old when it arrives
    assert not latch.on(estop(25 * S, False), now_ns=20 * S)    # 5 s in the future
    assert latch.engaged
    assert latch.on(estop(20 * S, False), now_ns=int(20.5 * S)) and not latch.engaged


def test_an_engage_holds_whatever_its_stamp_and_one_from_the_future_does_not_outlast_now():
    latch = EStopLatch(1.0)
    assert latch.on(estop(0, True), now_ns=50 * S) and latch.engaged   # stamp 0: still stops
    latch = EStopLatch(1.0)
    latch.on(estop(3600 * S, True), now_ns=50 * S)       # an hour ahead: kept at now
    assert latch.on(estop(51 * S, False), now_ns=51 * S) and not latch.engaged


def test_the_newest_engage_is_the_one_a_release_must_follow():
    latch = EStopLatch(1.0)
    latch.on(estop(10 * S, True), now_ns=10 * S)
    latch.on(estop(30 * S, True), now_ns=30 * S)
    assert not latch.on(estop(20 * S, False), now_ns=20 * S)
    assert latch.on(estop(30 * S, False), now_ns=30 * S)


def test_without_a_clock_only_the_order_is_checked_and_a_restarted_clock_can_release():
    latch = EStopLatch(1.0)
    latch.on(estop(40 * S, True), now_ns=None)
    assert not latch.on(estop(39 * S, False), now_ns=None)
    latch.restart_clock()                 # the sim started over: its time runs from 0 again
    assert latch.engaged and latch.on(estop(1 * S, False), now_ns=1 * S)

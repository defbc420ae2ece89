"""The bus over real Zenoh sessions on loopback: typed pub/sub, bad payloads, queries, stats."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest

from shared import messages as m
from shared.bus import Bus, RequestError
from shared.codec import encode
from tests.conftest import CountedGets, key_stats, loopback_config, wait_until

IMU = "sensors/imu"


def imu(i: int) -> m.Imu:
    return m.Imu(header=m.Header(stamp=1_000_000_000 + i * 5_000_000, frame_id="base_link"),
                 angular_velocity=m.Vector3(x=i * 0.001),
                 linear_acceleration=m.Vector3(z=9.81))


def wait_matched(publisher_bus: Bus, name: str, timeout: float = 5.0) -> None:
    """Wait until the publisher side sees a subscriber on the key."""
    zpub = publisher_bus.session.declare_publisher(publisher_bus.keys[name])
    try:
        assert wait_until(lambda: zpub.matching_status.matching, timeout)
    finally:
        zpub.undeclare()


def held_handler():
    """A handler that holds the dispatcher until released: (seqs got, inside, release, it)."""
    got, inside, release = [], threading.Event(), threading.Event()

    def slow(msg):
        inside.set()
        release.wait(5)
        got.append(msg.header.seq)

    return got, inside, release, slow


def test_typed_pub_sub_and_seq(bus_pair):
    server, client = bus_pair
    got = []
    server.subscribe(IMU, got.append)
    wait_matched(client, IMU)
    pub = client.publisher(IMU)
    for i in range(50):
        pub.put(imu(i))
    assert wait_until(lambda: len(got) == 50)
    assert [g.header.seq for g in got] == list(range(50))
    assert got[7].angular_velocity.x == pytest.approx(0.007)
    with pytest.raises(TypeError):
        pub.put(m.Goal(header=m.Header(stamp=0)))


def test_garbage_interleaved_with_valid_delivers_every_valid_one(bus_pair):
    server, client = bus_pair
    got = []
    server.cfg.limits.inbox_messages = 4000      # the 2000 sent at once all fit
    server.subscribe(IMU, got.append)
    wait_matched(client, IMU)
    import zenoh
    raw = client.session.declare_publisher(client.keys[IMU],
                                           congestion_control=zenoh.CongestionControl.BLOCK)
    garbage = [b"", b"\x00\x01", b"not msgpack at all", encode(m.Goal(header=m.Header(stamp=1))),
               encode(imu(0))[:-3]]
    for i in range(1000):
        raw.put(encode(imu(i)))
        raw.put(garbage[i % len(garbage)] or b"\xc1")
    assert wait_until(lambda: len(got) == 1000, 10)
    raw.undeclare()
    assert [g.angular_velocity.x for g in got] == [imu(i).angular_velocity.x for i in range(1000)]
    stats = server.snapshot(1.0)
    assert stats.keys[IMU].decode_errors == 1000
    assert stats.keys[IMU].msgs_in == 2000
    assert stats.keys[IMU].rate_hz == pytest.approx(200.0)


def test_keep_newest_drops_the_oldest_and_counts(bus_pair):
    server, client = bus_pair
    got, inside, release, slow = held_handler()
    server.subscribe(IMU, slow, keep=2)
    wait_matched(client, IMU)
    pub = client.publisher(IMU, block=True)
    pub.put(imu(0))
    assert inside.wait(5)            # the first message is now inside the slow handler
    for i in range(1, 11):
        pub.put(imu(i))
    # all ten arrived while the handler was busy: two kept, eight dropped and counted
    assert wait_until(lambda: server.waiting(IMU) == 10)
    release.set()
    assert wait_until(lambda: len(got) == 3)
    assert got == [0, 9, 10]
    assert server.snapshot(1.0).keys[IMU].drops == 8


def test_handler_errors_are_counted_and_delivery_goes_on(bus_pair):
    server, client = bus_pair
    got = []

    def handler(msg):
        if msg.header.seq % 2:
            raise RuntimeError("boom")
        got.append(msg.header.seq)

    server.subscribe(IMU, handler)
    wait_matched(client, IMU)
    pub = client.publisher(IMU)
    for i in range(10):
        pub.put(imu(i))
    assert wait_until(lambda: len(got) == 5)
    assert server.snapshot(1.0).handler_errors == 5


def backend_handler(request: m.BackendRequest) -> m.BackendReply:
    if request.op == "set" and request.backend not in ("rca", "semantic"):
        raise ValueError(f"unknown backend {request.backend!r}")
    return m.BackendReply(header=request.header, current=request.backend or "rca",
                          available=["rca", "semantic"])


def test_queryable_replies_and_errors(bus_pair):
    server, client = bus_pair
    server.queryable("terrain/backend", backend_handler)
    req = m.BackendRequest(header=m.Header(stamp=1))
    reply = client.request("terrain/backend", req, timeout=10.0, wait_for_service=True)
    assert reply.current == "rca" and reply.available == ["rca", "semantic"]
    with pytest.raises(RequestError, match="unknown backend 'nope'"):
        client.request("terrain/backend", m.BackendRequest(header=m.Header(stamp=1), op="set",
                                                           backend="nope"))
    # a malformed request gets an error reply naming the field, and serving goes on
    got = list(client.session.get(client.keys["terrain/backend"], payload=b"\x81\xa2op\x07",
                                  timeout=3))
    assert got and got[0].err is not None and b"header" in got[0].err.payload.to_bytes()
    assert client.request("terrain/backend", req).current == "rca"
    with pytest.raises(TypeError):
        client.request("terrain/backend", m.RecorderRequest(header=m.Header(stamp=1)))


def test_request_without_server_says_so(bus_pair):
    _, client = bus_pair
    # nobody answers the key: the query ends at once (not after its 30 s), and says so
    with pytest.raises(RequestError, match="no service answers"):
        client.request("recorder/control", m.RecorderRequest(header=m.Header(stamp=0)),
                       timeout=30.0)


def test_a_request_that_waits_for_its_service_is_answered_once_the_service_is_up(bus_pair):
    """``rca adapt status`` right after ``rca up --adapt``: the learner is still starting."""
    server, client = bus_pair
    counted = CountedGets(client.session)
    client.session = counted
    replies: list = []
    asker = threading.Thread(target=lambda: replies.append(client.request(
        "terrain/backend", m.BackendRequest(header=m.Header(stamp=1)), timeout=30.0,
        wait_for_service=True)))
    try:
        asker.start()
        assert counted.empty.wait(10)          # it asked, and no one answered
        server.queryable("terrain/backend", backend_handler)
        asker.join(30)
        assert replies and replies[0].current == "rca"
    finally:
        asker.join(30)
        client.session = counted._session


def test_liveliness_and_stats_message(endpoint):
    server = Bus(loopback_config(listen=endpoint), "measured")
    client = Bus(loopback_config(connect=endpoint), "observer", stats=False)
    try:
        assert wait_until(lambda: "measured" in client.alive(0.5))
        assert "observer" not in client.alive(0.5)       # a tool declares no token
        stats = []
        client.subscribe("stats/measured", stats.append)
        server.subscribe(IMU, lambda msg: None)
        wait_matched(client, IMU)
        pub = client.publisher(IMU)
        for i in range(20):
            pub.put(imu(i))
        # counts are totals, so some stats message holds all 20 even if an interval split them
        assert wait_until(lambda: any(IMU in s.keys and s.keys[IMU].msgs_in == 20
                                      for s in stats), 5)
        seen = [s for s in stats if IMU in s.keys]
        s = seen[-1]
        assert s.service == "measured"
        assert s.header.stamp == imu(19).header.stamp   # sensor time, not the wall clock
        assert any(x.keys[IMU].rate_hz == pytest.approx(200.0) for x in seen)
        assert any(x.latency_p50_ms is not None and x.latency_p99_ms >= x.latency_p50_ms
                   for x in seen)
        server.close()
        assert wait_until(lambda: "measured" not in client.alive(timeout=0.3), 5)
    finally:
        client.close()
        server.close()


def test_unknown_key_and_wrong_kind_are_refused(bus_pair):
    server, _ = bus_pair
    with pytest.raises(KeyError):
        server.publisher("sensors/sonar")
    with pytest.raises(ValueError):
        server.publisher("terrain/backend")
    with pytest.raises(ValueError):
        server.queryable("sensors/imu", lambda r: r)


PUBLISHER = textwrap.dedent("""
    import sys, time
    from shared import messages as m
    from shared.bus import Bus
    from tests.conftest import loopback_config
    from tests.shared.test_bus import imu, wait_matched
    with Bus(loopback_config(connect=sys.argv[1]), "child") as bus:
        wait_matched(bus, "sensors/imu")
        pub = bus.publisher("sensors/imu", block=True)
        for i in range(int(sys.argv[2])):
            pub.put(imu(i))
        sys.stdin.readline()     # the parent says when it has everything
""")


def test_two_processes_exchange_typed_messages(endpoint):
    got = []
    with Bus(loopback_config(listen=endpoint), "parent") as bus:
        bus.subscribe(IMU, got.append)
        child = subprocess.Popen([sys.executable, "-c", PUBLISHER, endpoint, "300"],
                                 stdin=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert wait_until(lambda: len(got) == 300, 60)
        finally:
            _, err = child.communicate("done\n", timeout=60)
        assert child.returncode == 0, err
    assert [g.header.seq for g in got] == list(range(300))
    assert all(g == imu(i).model_copy(update={"header": g.header}) for i, g in enumerate(got))


def test_junk_cannot_push_real_messages_out_of_a_keep_one_inbox(bus_pair):
    """keep=N keeps the newest N that decode: a flood of junk between two real frames
    leaves the real one to be delivered."""
    server, client = bus_pair
    got, inside, release, slow = held_handler()
    server.subscribe(IMU, slow, keep=1)
    wait_matched(client, IMU)
    import zenoh
    raw = client.session.declare_publisher(client.keys[IMU],
                                           congestion_control=zenoh.CongestionControl.BLOCK)
    pub = client.publisher(IMU, block=True)
    pub.put(imu(0))
    assert inside.wait(5)
    pub.put(imu(1))
    for _ in range(200):
        raw.put(b"junk of 64 bytes" * 4)
    assert wait_until(lambda: server.waiting(IMU) == 201)
    release.set()
    assert wait_until(lambda: len(got) == 2)
    raw.undeclare()
    assert got == [0, 1]
    assert server.snapshot(1.0).keys[IMU].decode_errors == 200


def test_a_flood_is_bounded_per_key_and_the_oldest_dropped(bus_pair):
    server, client = bus_pair
    got, inside, release, slow = held_handler()
    server.cfg.limits.inbox_messages = 50
    server.subscribe(IMU, slow)
    wait_matched(client, IMU)
    pub = client.publisher(IMU, block=True)
    pub.put(imu(0))
    assert inside.wait(5)
    for i in range(1, 201):
        pub.put(imu(i))
    assert wait_until(lambda: key_stats(server, IMU).drops == 150)
    release.set()
    assert wait_until(lambda: len(got) == 51)
    assert got == [0, *range(151, 201)]


def test_an_urgent_key_is_delivered_while_the_data_dispatcher_is_stuck(bus_pair):
    server, client = bus_pair
    inside, release, estops = threading.Event(), threading.Event(), []

    def stuck(msg):
        inside.set()
        release.wait(10)

    server.subscribe(IMU, stuck)
    server.subscribe("estop", estops.append, urgent=True)
    wait_matched(client, IMU)
    wait_matched(client, "estop")
    client.publisher(IMU, block=True).put(imu(0))
    assert inside.wait(5)
    client.publisher("estop", block=True).put(m.EStop(header=m.Header(stamp=0), engaged=True))
    try:
        assert wait_until(lambda: len(estops) == 1, 5)
    finally:
        release.set()


def test_oversized_payloads_are_refused_before_queueing(bus_pair):
    server, client = bus_pair
    got = []
    server.cfg.limits.max_message_bytes = 1000
    server.subscribe("goal", got.append)
    server.subscribe(IMU, got.append)
    wait_matched(client, "goal")
    wait_matched(client, IMU)
    import zenoh
    raw = client.session.declare_publisher(server.keys["goal"],
                                           congestion_control=zenoh.CongestionControl.BLOCK)
    raw.put(b"\x00" * 5000)
    # counted on arrival; nothing orders it against another key's messages, so wait for it
    assert wait_until(lambda: key_stats(server, "goal").refused == 1)
    raw.undeclare()
    client.publisher(IMU, block=True).put(imu(0))      # and the link still serves
    assert wait_until(lambda: len(got) == 1)
    assert isinstance(got[0], m.Imu) and server.waiting("goal") == 0


def test_sensor_clock_refuses_stamps_far_off_and_recovers_from_a_jump():
    from shared.sensor_clock import SensorClock

    clock = SensorClock(max_off_s=1.0, confirm_s=1.0, max_rate=10.0)
    s = 1_000_000_000
    wall = iter(1000.0 + i * 0.005 for i in range(10_000))   # arrivals 5 ms apart
    assert all(clock.accept(10 * s + i * s // 100, next(wall)) for i in range(100))   # 10-11 s
    assert not clock.accept(3600 * s, next(wall))       # one stamp 1 h ahead: refused
    assert not clock.accept(21 * s, next(wall))         # one 10 s ahead: refused
    assert clock.accept(11 * s, next(wall)) and clock.now == 11 * s   # the clock has not moved
    assert not clock.accept(1 * s, next(wall))          # one 10 s behind: refused too
    assert clock.accept(10 * s + s // 2, next(wall))    # late within the offset: delivered
    assert clock.now == 11 * s
    # a replay starting 100 s later: refused until its stamps span 1 s, then the clock
    later = [111 * s + i * s // 10 for i in range(12)]
    assert [clock.accept(t, next(wall)) for t in later] == [False] * 10 + [True, True]
    assert clock.now == later[-1]
    # a sim restarted at 0: refused until its stamps span 1 s, then the clock
    restart = [i * s // 10 for i in range(12)]
    assert [clock.accept(t, next(wall)) for t in restart] == [False] * 10 + [True, True]
    assert clock.now == s + s // 10
    # the service was stopped for 3 s of wall time: 3 s later stamps are taken at once
    assert clock.accept(4 * s + s // 10, 2000.0)
    assert not clock.accept(3600 * s, 2000.01)           # but not an hour


@contextlib.contextmanager
def image_link(endpoint, router: dict, sender: dict, receiver: dict):
    """A router and two clients with these ``[zenoh]`` settings each, an image publisher on
    one and on the other a typed subscription and a raw one that notes whether each
    sample came as shared memory: yields (publisher, shared memory seen, typed)."""
    buses = []
    try:
        for name, settings in (("router", router), ("sender", sender), ("receiver", receiver)):
            c = loopback_config(listen=endpoint, mode="peer") if name == "router" else \
                loopback_config(connect=endpoint, mode="client")
            for k, v in settings.items():
                setattr(c.zenoh, k, v)
            buses.append(Bus(c, name, mode="router" if name == "router" else None, stats=False))
        _, pub_bus, sub_bus = buses
        seen, typed = [], []
        sub_bus.declare_raw_subscriber(sub_bus.keys["sensors/camera/image"],
                                       lambda s: seen.append(s.payload.as_shm() is not None))
        sub_bus.subscribe("sensors/camera/image", typed.append)
        pub = pub_bus.publisher("sensors/camera/image", block=True)
        assert wait_until(lambda: pub.matched, 5)
        yield pub, seen, typed
    finally:
        for b in reversed(buses):
            b.close()


@pytest.mark.parametrize("shared_memory", [True, False])
def test_large_payloads_to_the_same_host_go_through_shared_memory(endpoint, shared_memory):
    """``[zenoh] shared_memory`` (on by default): an image published to a subscriber on
    this host arrives as a shared-memory buffer through the router, not through its socket;
    off, through the socket.  Either way the typed message is the same."""
    on = {"shared_memory": shared_memory}
    with image_link(endpoint, on, on, on) as (pub, seen, typed):
        pixels = np.random.default_rng(0).integers(0, 255, (480, 640, 3), np.uint8)
        # the first ones may go by socket while the shared segment is set up (longer on a
        # loaded machine): send until one comes through shared memory, at most 20
        for i in range(20):
            pub.put(m.Image.from_array(m.Header(stamp=1 + i), pixels))
            assert wait_until(lambda n=i + 1: len(seen) == n and len(typed) == n, 10)
            if seen[-1]:
                break
        assert seen[-1] if shared_memory else not any(seen)
        assert typed[-1].data == pixels.tobytes()


@pytest.mark.parametrize("case", ["pool too small", "receiver without shared memory"])
def test_large_payloads_fall_back(endpoint, case, caplog):
    """A message the sender's pool has no room for goes as bytes (said once in the log);
    one to a process that cannot map shared memory (another host, another container)
    through the socket.  Either way it arrives whole."""
    sender = {"shared_memory_pool": 1 << 20} if case == "pool too small" else {}
    receiver = {"shared_memory": False} if case != "pool too small" else {}
    with image_link(endpoint, {}, sender, receiver) as (pub, seen, typed):
        pixels = np.random.default_rng(1).integers(0, 255, (768, 1024, 3), np.uint8)  # 2.4 MB
        for i in range(3):
            pub.put(m.Image.from_array(m.Header(stamp=1 + i), pixels))
        assert wait_until(lambda: len(seen) == 3 and len(typed) == 3, 10)
        assert all(t.data == pixels.tobytes() for t in typed)
        if case == "pool too small":
            assert "shared memory pool: out of memory" in caplog.text
        else:
            assert not any(seen)


def test_a_process_makes_its_pool_at_its_first_large_message_sized_to_it(endpoint, caplog):
    """A reader keeps each writer's pool mapped after the writer dies (zenoh #2787), so a
    pool costs every restart: a process that sends nothing large makes none, bulk keys or
    not (a 51 kB costmap goes through the socket); its first large message makes one for
    ``POOL_MESSAGES`` of that size, within ``shared_memory_pool``, said once in the log and
    counted in its stats (``shm_pool``, what ``rca status`` shows)."""
    caplog.set_level("INFO", logger="rca.bus")
    frame = m.Image.from_array(m.Header(stamp=1), np.zeros((480, 640, 3), np.uint8))  # 900 kB
    costmap = m.Costmap(header=m.Header(stamp=1), resolution=0.1, origin_x=0.0, origin_y=-5.0,
                        backend="rca", cost=np.zeros((80, 80), np.float32),
                        confidence=np.ones((80, 80), np.float32))
    with Bus(loopback_config(listen=endpoint), "camera", stats=False) as camera, \
            Bus(loopback_config(connect=endpoint), "terrain", stats=False) as terrain:
        terrain.publisher("terrain/costmap").put(costmap)
        assert "shm_pool" not in terrain.snapshot(1.0).counters
        images = camera.publisher("sensors/camera/image")
        assert "shm_pool" not in camera.snapshot(1.0).counters   # declared: nothing sent yet
        images.put(frame)
        assert camera.snapshot(1.0).counters["shm_pool"] == 1
        assert "camera: shared memory pool on (8 MB, for messages of 900 kB)" in caplog.text
        images.put(frame)                                    # one pool per process, said once
        assert caplog.text.count("camera: shared memory pool on") == 1
        assert "terrain: shared memory pool" not in caplog.text


def test_the_router_forwards_no_message_over_its_keys_limit(endpoint):
    """What the router drops: a put on a small key above max_message_bytes (stats, the
    estop...) and one on a bulk key above max_bulk_bytes; what it forwards: the messages
    within the limits sent after them on the same keys (zenoh keeps a publisher's order
    per key, so their arrival shows the large ones were not just late).  A message over
    the bulk limit costs the sender its link (the router stops reassembling it and
    drops the link); the sender's session connects again, and its small puts arrive."""
    router_cfg = loopback_config(listen=endpoint)
    client = loopback_config(connect=endpoint, mode="client")
    lim = router_cfg.limits
    with Bus(router_cfg, "router", mode="router", stats=False), \
            Bus(client, "listener", stats=False) as listener, \
            Bus(client, "stranger", stats=False, identity="viewer") as stranger:
        got: dict[str, list[int]] = {"stats": [], "image": []}
        listener.session.declare_subscriber(
            listener.keys["stats/viewer"], lambda s: got["stats"].append(len(s.payload)))
        listener.session.declare_subscriber(
            listener.keys["sensors/camera/image"], lambda s: got["image"].append(len(s.payload)))
        for key, big, small in (("stats/viewer", lim.max_message_bytes + 100_000, 1000),
                                ("sensors/camera/image", lim.max_bulk_bytes + 200_000, 5000)):
            pub = stranger.session.declare_publisher(stranger.keys[key])
            assert wait_until(lambda pub=pub: pub.matching_status.matching, 5)
            pub.put(bytes(big))
            name = "stats" if key.startswith("stats") else "image"
            assert wait_until(lambda name=name, small=small, pub=pub: pub.put(bytes(small))
                              or small in got[name], 20), got
            assert set(got[name]) == {small}
            pub.undeclare()

"""Ground-station traffic the control loop survives: rate limits per sender and kind, a message budget
per poll, and no amplification.

The limiter is stepped with explicit times; the station runs over real loopback UDP (``Rig`` of
``test_gcs_link``), flooded from a raw socket so the flood costs the test nothing to build.
"""

from __future__ import annotations

import select
import socket
import time

import pytest
from pymavlink.dialects.v20 import common
from test_gcs_link import Rig

from autopilot.gcs.limits import LINK_RATES, MESSAGES_PER_POLL, SENDER_RATES, RequestLimiter
from autopilot.params import ParamTable
from autopilot.wire.link import RESYNCS_PER_READ

STRANGER = 77


def _allowed(lim: RequestLimiter, kind: str, sender: int, steer: bool, times) -> int:
    return sum(lim.allow(kind, sender, steer, t) for t in times)


def test_a_stranger_gets_one_parameter_list_per_ten_seconds():
    lim = RequestLimiter()
    # 5,000 requests a second for 8 s: the burst of one, then one per 10 s.
    assert _allowed(lim, "PARAM_REQUEST_LIST", STRANGER, False, [i / 5000 for i in range(40_000)]) == 1
    assert lim.allow("PARAM_REQUEST_LIST", STRANGER, False, 10.01)


def test_a_steering_station_gets_a_list_a_second_after_its_burst():
    lim = RequestLimiter()
    rate = SENDER_RATES[True]["list"]
    n = _allowed(lim, "PARAM_REQUEST_LIST", 255, True, [i / 5000 for i in range(40_000)])
    # the burst at t = 0, then a token each second: at t = 1, ..., 7 s of the [0, 8) s flood.
    assert (rate.burst, rate.per_s) == (3.0, 1.0) and n == 3 + 7


def test_claimed_system_ids_share_the_links_bucket():
    lim = RequestLimiter()
    shared = LINK_RATES["list"]
    # one datagram's worth of requests, each from another claimed id, all at one instant
    assert sum(lim.allow("PARAM_REQUEST_LIST", s, False, 0.0) for s in range(1, 255)) == int(shared.burst)


def test_a_refused_request_spends_no_token_of_the_other_bucket():
    lim = RequestLimiter()
    assert lim.allow("PARAM_REQUEST_LIST", STRANGER, False, 0.0)
    for _ in range(100):  # the stranger's own bucket is empty: the link's must stay untouched
        assert not lim.allow("PARAM_REQUEST_LIST", STRANGER, False, 0.0)
    assert _allowed(lim, "PARAM_REQUEST_LIST", 255, True, [0.0] * 10) == int(LINK_RATES["list"].burst) - 1


def test_heartbeats_are_never_limited():
    lim = RequestLimiter()
    assert _allowed(lim, "HEARTBEAT", STRANGER, False, [0.0] * 10_000) == 10_000


def test_attitude_targets_at_fifty_hz_from_the_steering_station_are_all_taken():
    lim = RequestLimiter()
    assert _allowed(lim, "SET_ATTITUDE_TARGET", 255, True, [i / 50 for i in range(500)]) == 500


@pytest.fixture
def rig():
    r = Rig(params=ParamTable())
    yield r
    r.close()


def _request_list(sender: int) -> bytes:
    mav = common.MAVLink(None, srcSystem=sender, srcComponent=190)
    return mav.param_request_list_encode(1, 1).pack(mav)


@pytest.mark.system
def test_a_flooding_stranger_gets_back_less_than_it_sends(rig):
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.setblocking(False)
    try:
        packet = _request_list(STRANGER)
        sent = got = 0
        for i in range(4000):
            flood.sendto(packet, ("127.0.0.1", rig.port))
            sent += len(packet)
            if i % 50 == 0:
                rig.now_s += 0.01  # the station's clock: 4000 requests over 0.8 s
                rig.gs.handle(rig.now_s)
            try:
                while True:
                    got += len(flood.recv(65536))
            except BlockingIOError:
                pass
        deadline = time.monotonic() + 5.0
        while rig.vehicle.counters.get("gcs_rx_PARAM_REQUEST_LIST", 0) < 4000 and time.monotonic() < deadline:
            rig.gs.handle(rig.now_s)
        time.sleep(0.05)
        try:
            while True:
                got += len(flood.recv(65536))
        except BlockingIOError:
            pass
    finally:
        flood.close()
    c = rig.vehicle.counters
    lists = c.get("gcs_param_lists", 0)
    assert lists == 1, "a stranger gets one list per 10 s of the station's clock"
    assert c["gcs_shed_PARAM_REQUEST_LIST"] + lists == c["gcs_rx_PARAM_REQUEST_LIST"]
    assert got <= 10 * sent and got < 4000  # one list (about 1.9 kB) against 4000 requests


def test_one_poll_handles_at_most_its_budget_and_loses_nothing_of_a_large_datagram(rig):
    mav = rig.client.mav
    one = b"".join(mav.param_request_read_encode(1, 1, b"", i % 10).pack(mav) for i in range(MESSAGES_PER_POLL * 3))
    rig.client.conn.write(one)  # one datagram of 192 requests
    deadline = time.monotonic() + 5.0
    while not rig.gs.queued and time.monotonic() < deadline:
        rig.gs.handle(rig.now_s, budget=0)
        rig.gs.handle(rig.now_s, budget=1)
    handled = [rig.vehicle.counters.get("gcs_rx_PARAM_REQUEST_READ", 0)]
    for _ in range(4):
        rig.gs.handle(rig.now_s)
        handled.append(rig.vehicle.counters.get("gcs_rx_PARAM_REQUEST_READ", 0))
    assert handled == [1, 1 + MESSAGES_PER_POLL, 1 + 2 * MESSAGES_PER_POLL, 3 * MESSAGES_PER_POLL,
                       3 * MESSAGES_PER_POLL]
    assert not rig.gs.queued


def test_datagrams_of_garbage_are_bounded_per_poll_too(rig):
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(3 * MESSAGES_PER_POLL):
            junk.sendto(b"\xfd\x09garbage that is no MAVLink", ("127.0.0.1", rig.port))
        time.sleep(0.05)
        before = rig.vlink.counters.rx_datagrams
        rig.gs.handle(rig.now_s)
        assert rig.vlink.counters.rx_datagrams - before == MESSAGES_PER_POLL  # 192 waiting: the bound, not the queue
    finally:
        junk.close()


def _drain(rig, datagrams: int) -> None:
    """Handle polls until the link has read ``datagrams`` more datagrams."""
    want = rig.vlink.counters.rx_datagrams + datagrams
    deadline = time.monotonic() + 30.0
    while rig.vlink.counters.rx_datagrams < want and time.monotonic() < deadline:
        rig.gs.handle(rig.now_s)
    assert rig.vlink.counters.rx_datagrams == want


def test_one_datagram_of_garbage_costs_a_bounded_parse_not_a_frame(rig):
    """One 65,000-byte datagram of 0xFD bytes cost pymavlink's parser (each byte a candidate frame,
    the rest of the datagram copied for each rescan) 0.4 s, and failed an armed vehicle safe: every
    byte of such a datagram past DATAGRAM_PARSE_BYTES is dropped, at most RESYNCS_PER_READ candidates
    of a read are rescanned, and runs of garbage are skipped at C speed. 40 hostile datagrams cost a few
    ms of CPU now (20 s before); the bound is 25 x that, for a loaded machine, and far below before."""
    import random

    rng = random.Random(1)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    junk.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
    datagrams = [b"\xfd" * 65000, bytes(rng.randrange(256) for _ in range(65000)), b"\xfe" * 1400,
                 bytes(rng.randrange(256) for _ in range(1400))] * 10
    try:
        cpu0 = time.process_time()
        for d in datagrams:
            junk.sendto(d, ("127.0.0.1", rig.port))
            _drain(rig, 1)
        cpu_s = time.process_time() - cpu0
    finally:
        junk.close()
    c = rig.vlink.counters
    assert c.rx_oversize == 20 and c.rx_resync <= RESYNCS_PER_READ * len(datagrams)
    assert cpu_s < 0.5
    rig.send(rig.client.mav.param_request_read_encode(1, 1, b"PTCH_LAMBDA", -1))
    assert rig.pump(lambda: any(m.get_type() == "PARAM_VALUE" for m in rig.received))


def _unknown_id_frame(msgid: int, seq: int) -> bytes:
    """A MAVLink 2 frame of an id no dialect has (pymavlink cannot check its CRC, so any CRC passes)."""
    payload = b"\x01\x02\x03"
    return bytes([0xFD, len(payload), 0, 0, seq & 0xFF, STRANGER, 190]) + msgid.to_bytes(3, "little") \
        + payload + b"\x00\x00"


def test_made_up_message_ids_grow_no_counter_and_no_rate_bucket(rig):
    """A sender of new unknown ids each frame grew the autopilot by 6.5 MB/s (a counter and two token
    buckets per id, never freed): unknown ids are counted in one counter and metered by none."""
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(2000):
            junk.sendto(_unknown_id_frame(0x800000 + i, i), ("127.0.0.1", rig.port))
            if i % 100 == 99:
                _drain(rig, 100)
    finally:
        junk.close()
    assert rig.vehicle.counters["gcs_rx_unknown"] == 2000
    assert not [k for k in rig.vehicle.counters if "UNKNOWN" in k]
    assert len(rig.gs.limiter._senders) <= 1 and len(rig.gs.limiter._link) <= 1  # the rig's own hello at most


def test_a_sensor_frame_waiting_stops_the_stations_work_after_one_message(rig):
    """A flood within the rate limits (64 messages a poll, ~3 ms) made a real-time simulator, which takes
    the answer 2 ms after its frame, find 30-42 % of its frames unanswered: a frame waiting on the sim
    link stops the station's work, which goes on at the next poll (one message a poll at least)."""
    sim_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim_rx.bind(("127.0.0.1", 0))
    try:
        mav = rig.client.mav
        rig.client.conn.write(b"".join(mav.param_request_read_encode(1, 1, b"", i % 10).pack(mav) for i in range(40)))
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(b"frame", sim_rx.getsockname())
        time.sleep(0.05)

        def frame_waiting() -> bool:
            return bool(select.select([sim_rx], [], [], 0.0)[0])

        before = rig.vehicle.counters.get("gcs_rx_PARAM_REQUEST_READ", 0)
        rig.gs.handle(rig.now_s, frame_waiting=frame_waiting)
        assert rig.vehicle.counters.get("gcs_rx_PARAM_REQUEST_READ", 0) - before == 1 and rig.gs.queued
        sim_rx.recv(100)  # the frame answered
        rig.gs.handle(rig.now_s, frame_waiting=frame_waiting)
        assert rig.vehicle.counters["gcs_rx_PARAM_REQUEST_READ"] - before == 40 and not rig.gs.queued
    finally:
        sim_rx.close()

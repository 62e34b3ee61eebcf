"""A serial device that goes away (an unplugged USB adapter, a hung-up line) and comes back: the link
closes it, says so once, sleeps instead of spinning on the failing read, and opens it again."""

from __future__ import annotations

import time

from loop_harness import ReplugNullModem

from autopilot.vehicle.flight_computer import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID
from autopilot.wire.dialect import MAVLINK
from autopilot.wire.link import REOPEN_S, Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID


def _heartbeat(link: Link):
    return link.mav.heartbeat_encode(MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_GENERIC, 0, 0, 0)


def _received(link: Link, timeout_s: float = 2.0) -> list:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        link.wait(0.02)
        got = link.recv_all()
        if got:
            return got
    return []


def _poll_for(link: Link, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.wait(0.01)
        link.recv_all()


def test_unplugged_serial_device_is_closed_said_once_and_reopened_when_it_returns(tmp_path):
    modem = ReplugNullModem(str(tmp_path / "ttyUSB0"))
    far = Link(f"{modem.dev1},115200", SIM_SYSTEM_ID, SIM_COMPONENT_ID, name="far")
    near = Link(f"{modem.dev2},115200", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="sim")
    events: list[tuple[str, str]] = []
    near.on_device_event = lambda severity, text: events.append((severity, text))
    try:
        far.send(_heartbeat(far))
        assert [m.get_type() for m in _received(near)] == ["HEARTBEAT"]

        modem.unplug()
        cpu0 = time.process_time()
        _poll_for(near, 3 * REOPEN_S)
        cpu_s = time.process_time() - cpu0
        assert near.device_lost
        # One loss, not a failed read counted as bad data on every poll (the old link counted
        # 660,000 in 3 s and spun at 66 % CPU); the reopen attempts while the device is absent say nothing.
        assert near.counters.device_lost == 1 and near.counters.rx_bad == 0
        assert len(events) == 1 and events[0][0] == "critical"
        assert "serial device" in events[0][1] and "lost" in events[0][1] and "again every 0.5 s" in events[0][1]
        # 1.5 s of polling a lost device sleeps: a spinning loop would take about 1.5 s of CPU.
        assert cpu_s < 0.5
        near.send(_heartbeat(near))  # dropped and counted, not raised
        assert near.counters.tx_errors == 1

        modem.replug()
        _poll_for(near, 2 * REOPEN_S)
        assert not near.device_lost and near.counters.device_reopened == 1
        assert events[1] == ("info", f"sim link: serial device {modem.dev2} open again")
        far.send(_heartbeat(far))
        assert [m.get_type() for m in _received(near)] == ["HEARTBEAT"]
        near.send(_heartbeat(near))
        assert [m.get_type() for m in _received(far)] == ["HEARTBEAT"]
        assert len(events) == 2
    finally:
        near.close()
        far.close()
        modem.close()


def test_a_second_loss_after_traffic_resumed_is_said_again(tmp_path):
    """Each loss the user can act on is said: after bytes came through again, a new loss is new news."""
    modem = ReplugNullModem(str(tmp_path / "ttyACM0"))
    far = Link(f"{modem.dev1},115200", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    near = Link(f"{modem.dev2},115200", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="gcs0")
    events: list[str] = []
    near.on_device_event = lambda severity, text: events.append(text)
    try:
        for _ in range(2):
            modem.unplug()
            _poll_for(near, REOPEN_S)
            modem.replug()
            _poll_for(near, 2 * REOPEN_S)
            far.send(_heartbeat(far))
            assert _received(near)
        assert near.counters.device_lost == 2 and near.counters.device_reopened == 2
        assert [("lost" in t, "open again" in t) for t in events] == [(True, False), (False, True)] * 2
    finally:
        near.close()
        far.close()
        modem.close()

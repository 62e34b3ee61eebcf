"""An ArduPilot vehicle's log (ardupilotmega dialect) is read, forwarded and counted whole.

The log is written by ``tests/ardupilot_log.py`` with pymavlink's ardupilotmega dialect: the
ArduPilot messages a reader of ``common`` alone drops, three (sysid, compid) streams with known
sequence gaps, and, in one variant, records of an id no dialect knows.
"""

from __future__ import annotations

import re
import subprocess
import sys

import ardupilot_log
import pytest
from rich.console import Console
from test_replay_play import Listener

from autopilot.wire.dialect import DIALECT, MAVLINK
from autopilot.wire.link import Link
from tools import cli
from tools.logs.reader import iter_records, scan
from tools.monitor import MonitorState, _tlog_messages, feed_all, render
from tools.replay_play import play


@pytest.fixture(scope="module")
def apm_log(tmp_path_factory):
    return ardupilot_log.build(tmp_path_factory.mktemp("apm") / "arduplane.tlog")


@pytest.fixture(scope="module")
def apm_log_with_unknown(tmp_path_factory):
    return ardupilot_log.build(tmp_path_factory.mktemp("apm") / "arduplane-unknown.tlog", unknown=True)


def mavloss(path) -> str:
    """pymavlink's own mavloss tool on the file, as a user runs it: its output."""
    return subprocess.run([sys.executable, "-m", "pymavlink.tools.mavloss", str(path)],
                          capture_output=True, text=True, check=True).stdout


def mavloss_by_source(path) -> dict[tuple[int, int], tuple[int, int]]:
    """mavloss's table: (packets, lost) per (sysid, compid)."""
    out = mavloss(path)
    rows = re.findall(r"^\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+[\d.]+%$", out, re.M)
    assert rows, out
    return {(int(s), int(c)): (int(n), int(lost)) for s, c, n, lost in rows}


def mavloss_total_percent(path) -> float:
    """mavloss's "Total: N packets, L lost X%" figure."""
    found = re.search(r"^Total: \d+ packets, \d+ lost ([\d.]+)%$", mavloss(path), re.M)
    assert found is not None
    return float(found[1])


def screen_text(state: MonitorState) -> str:
    screen = Console(width=160, record=True)
    screen.print(render(state, state.last_any_s or 0.0))
    return screen.export_text()


def test_the_project_dialect_holds_ardupilotmega_whole():
    """``all``: every ardupilotmega message with the same id, name, fields and CRC_EXTRA, so an
    ArduPilot log reads as it did, plus the standard modes protocol the vehicle answers."""
    from pymavlink.dialects.v20 import ardupilotmega as apm
    assert DIALECT == "all" and MAVLINK.__name__.endswith(".all")
    for msg_id, cls in apm.mavlink_map.items():
        ours = MAVLINK.mavlink_map[msg_id]
        assert (ours.msgname, ours.fieldnames, ours.crc_extra) == (cls.msgname, cls.fieldnames, cls.crc_extra)
    assert {435, 436, 437} <= set(MAVLINK.mavlink_map)
    assert all(i in MAVLINK.mavlink_map for i in (150, 152, 163, 164, 165, 168, 174, 178, 182, 193))


def test_tlog_reader_reports_no_ardupilotmega_message_unknown(apm_log):
    s = scan(apm_log.path)
    assert s.unknown_ids == {} and not s.problems()
    assert s.records == sum(apm_log.counts.values())
    assert {name: s.count(name) for name in apm_log.counts} == apm_log.counts
    for name in ardupilot_log.ARDUPILOT_ONLY:
        assert s.count(name, 1) == 60, name


def test_tlog_reader_yields_records_of_unknown_ids_raw_only_when_asked(apm_log_with_unknown):
    path = apm_log_with_unknown.path
    assert scan(path).unknown_ids == {ardupilot_log.UNKNOWN_ID: 6}
    assert not [m for _, m in iter_records(path) if m.get_type().startswith("UNKNOWN")]
    raw = [m for _, m in iter_records(path, unknown=True) if m.get_type().startswith("UNKNOWN")]
    assert len(raw) == 6
    assert {(m.get_srcSystem(), m.get_srcComponent(), m.get_msgId()) for m in raw} == {(1, 1, ardupilot_log.UNKNOWN_ID)}


@pytest.mark.parametrize("with_unknown", [False, True])
def test_replay_play_forwards_every_message_of_an_ardupilot_vehicle(apm_log, apm_log_with_unknown, with_unknown):
    """Every packet the vehicle (system 1: autopilot and gimbal) sent, unknown ids included, arrives
    byte for byte and in order over real UDP; the ground station's packets are not played."""
    log = apm_log_with_unknown if with_unknown else apm_log
    want = [bytes(m.get_msgbuf()) for _, m in iter_records(log.path, sysids=(1,), unknown=True)]
    assert sorted(want) == sorted(log.of_system(1))
    listener = Listener()
    sender = Link(f"udpout:127.0.0.1:{listener.port}", 255, 190)
    try:
        stats = play(str(log.path), sender, sysid=1, speed=20.0)
    finally:
        sender.close()
        listener.close()
    got = [data for _, data in listener._datagrams]
    assert stats.sent == len(want) == len(got)
    assert got == want


def test_replay_play_command_says_it_sent_every_vehicle_message(apm_log_with_unknown, capsys):
    listener = Listener()
    try:
        rc = cli.main(["replay", "play", str(apm_log_with_unknown.path), "--out",
                       f"udpout:127.0.0.1:{listener.port}", "--speed", "50"])
    finally:
        listener.close()
    n = len(apm_log_with_unknown.of_system(1))
    assert rc == 0
    assert f"sent {n} messages" in capsys.readouterr().out
    assert len(listener._datagrams) == n


@pytest.mark.system
def test_monitor_loss_per_component_is_mavloss_arithmetic(apm_log):
    state = feed_all(MonitorState(), _tlog_messages(str(apm_log.path), []))
    ours = state.loss_by_source()
    expected = {src: (len(p), apm_log.lost(src)) for src, p in apm_log.packets.items()}
    assert ours == expected
    assert ours == mavloss_by_source(apm_log.path)
    assert state.vehicle_sysid == 1 and state.bad_data == 0 and state.errors == 0
    text = screen_text(state)
    assert re.search(r"1/1 vehicle\s+1080\s+9\s+0\.8%", text) and re.search(r"1/154\s+60\s+2\s+3\.2%", text)
    assert "AHRS2" in text and "UNKNOWN" not in text


@pytest.fixture(scope="module")
def lossy_log(tmp_path_factory):
    return ardupilot_log.build_lossy(tmp_path_factory.mktemp("apm") / "lossy.tlog")


@pytest.mark.system
def test_the_monitors_loss_on_a_lossy_link_is_mavloss_figure(lossy_log):
    """A link that lost packets (sequence numbers skipped by the autopilot, its gimbal and the ground
    station; a radio numbering its own): the monitor's loss per source and in all is what pymavlink's
    mavloss prints for the same tlog file."""
    state = feed_all(MonitorState(), _tlog_messages(str(lossy_log.path), []))
    expected = {src: (len(lossy_log.packets[src]), lossy_log.lost(src)) for src in lossy_log.dropped}
    assert state.loss_by_source() == expected == mavloss_by_source(lossy_log.path)
    total = state.total_loss()
    assert abs(total.percent - mavloss_total_percent(lossy_log.path)) < 1.0
    assert (total.received, total.lost) == (1823, 97)
    text = screen_text(state)
    assert re.search(r"1/1 vehicle\s+1714\s+86\s+4\.8%", text) and re.search(r"total\s+1823\s+97\s+5\.1%", text)
    # Each gap fell just before a HEARTBEAT: charged to the message after it, as the monitor did, that
    # was "HEARTBEAT 100 lost 46.2 %" on a 4.8 % link. No message type is charged a loss now.
    assert re.search(r"HEARTBEAT \(1\)\s+100\s+\S+\s*│", text), text
    assert "46." not in text


@pytest.mark.system
def test_monitor_counts_unknown_ids_as_received_not_lost(apm_log_with_unknown):
    state = feed_all(MonitorState(), _tlog_messages(str(apm_log_with_unknown.path), []))
    log = apm_log_with_unknown
    assert state.loss_by_source() == {src: (len(p), log.lost(src)) for src, p in log.packets.items()}
    # mavloss skips what its dialect does not know and charges those packets as lost: 5 of the
    # 6, as the last one ends the log and no packet after it shows the gap
    assert mavloss_by_source(log.path)[(1, 1)] == (len(log.packets[(1, 1)]) - 6, log.lost((1, 1)) + 5)

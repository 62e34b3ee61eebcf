"""Reliability benchmark: fuzzed datagrams on the sim link and the GCS link
against a flying loop, and what they cost.

The autopilot is a real subprocess (``python -m tools.cli autopilot``); the bridge runs here, in
lockstep, unpaced, over one long flight. Before each sensor frame the bridge sends its share of
the fuzz (``K`` datagrams, from separate sockets), so every bad datagram lands between two good
frames and every good frame lost is counted exactly: the multiset of real ATTITUDE packets the
bridge sent (its tlog) against those the autopilot received (its tlog), and the multiset of
HIL_ACTUATOR_CONTROLS the autopilot sent against those the bridge received.

Per link it reports: crashes (the autopilot's exit code and any traceback; an exception of the
bridge), every actuator frame the autopilot emitted decoded and checked (controls[u] in [-1, 1],
all finite, theta_c and dtheta_c within PTCH_CMD_*; PWM in [1000, 2000]), good frames lost
(sensor, actuator), bridge resends, failsafes (the autopilot's STATUSTEXTs the bridge logs),
RMS e over [5, 10] s against the same flight undisturbed, whether the true-state log is byte
identical to the undisturbed one, the autopilot's own counters, and the wall time.

Run from the repository root (so the worktree's packages are imported):

    python -m bench.bench_reliability [--datagrams 1000000] [--duration 120] [--seed 1]
        [--links sim,gcs] [--out out/bench_reliability] [--json FILE]
    python -m bench.bench_reliability --case flood     # a 5,000/s PARAM_REQUEST_LIST flood
    python -m bench.bench_reliability --case restart   # a lockstep simulator, then an autopilot,
                                                       # killed and replaced mid-flight

(the two cases: ``bench/reliability_cases.py``).

Seeded and reproducible: the same seed sends the same datagrams in the same places.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import autopilot
from autopilot.core.scenario import Scenario
from autopilot.gcs.params import wire_value
from autopilot.params import PARAM_BY_NAME, PARAM_SPECS
from autopilot.vehicle.modes import Mode
from autopilot.wire.link import MAVLINK, Link
from autopilot.wire.sim_link import (
    CONTROL_DTHETA_C,
    CONTROL_DU,
    CONTROL_THETA_C,
    CONTROL_U,
    SIM_COMPONENT_ID,
    SIM_SYSTEM_ID,
)
from autopilot.wire.tlog import TlogWriter
from sim_bridge.bridge import Bridge, BridgeError, TrueStateLog, read_true_log
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.demo import free_udp_port, true_log_metrics
from tools.logs.reader import iter_records

M = MAVLINK
ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
F32_MAX = struct.unpack("<f", struct.pack("<I", 0x7F7FFFFF))[0]
EXTREMES = (math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30, -1e30, 1e10, -1e10)
GCS_ID = (255, 190)
AP_ID = (1, 1)
SIM_ID = (SIM_SYSTEM_ID, SIM_COMPONENT_ID)
PROBE_EVERY = 1000
"""GCS link: one good request (REQUEST_MESSAGE AUTOPILOT_VERSION from 255) per this many bad datagrams."""
EPS = 1e-6

SIM_CLASSES = {  # share of the sim link's datagrams; "ap:" to the autopilot's port, "br:" to the bridge's
    "ap:random": 8, "ap:garbage+packet": 4, "ap:truncated": 8, "ap:bitflip1": 6, "ap:bitflipN": 6,
    "ap:badcrc": 6, "ap:extreme_old_ts": 6, "ap:foreign_ids": 8, "ap:timestamp": 8,
    "br:random": 6, "br:garbage+packet": 2, "br:truncated": 6, "br:bitflip1": 4, "br:bitflipN": 4,
    "br:badcrc": 4, "br:extreme": 4, "br:foreign_ids": 6, "br:timestamp": 4,
}
GCS_CLASSES = {
    "random": 10, "garbage+packet": 5, "truncated": 10, "bitflip1": 8, "bitflipN": 8, "badcrc": 8,
    "foreign_control": 20, "allowed_bad_values": 15, "not_for_us": 4, "read_only": 12,
}


def weighted(classes: dict[str, int]) -> tuple[list[str], list[int]]:
    names = list(classes)
    cum, total = [], 0
    for n in names:
        total += classes[n]
        cum.append(total)
    return names, cum


class Packer:
    """pymavlink encoders, one per (sysid, compid), each with its own sequence number."""

    def __init__(self) -> None:
        self._mavs: dict[tuple[int, int], object] = {}

    def pack(self, msg, ids: tuple[int, int]) -> bytes:
        mav = self._mavs.get(ids)
        if mav is None:
            mav = self._mavs[ids] = M.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(data)


class Fuzzer:
    """Seeded generator of the bad datagrams, one class at a time; it knows the frame clock
    (``t_last`` answered, ``t_next`` about to be sent) so timestamps can be chosen old, duplicate,
    in sequence or far ahead."""

    def __init__(self, seed: int, classes: dict[str, int]) -> None:
        self.rng = random.Random(seed)
        self.packer = Packer()
        self.names, self.cum = weighted(classes)
        self.sent: Counter[str] = Counter()
        self.collisions: list[str] = []
        """Corrupted datagrams pymavlink still parses as a valid message (CRC-16 collisions): hex."""
        self.unknown_ids = 0
        """Corrupted datagrams pymavlink parses as a message of an unknown id (it cannot check their CRC)."""
        self._check = M.MAVLink(None)
        self._check.robust_parsing = True
        self.t_last = 0
        self.t_next = 0

    def pick(self) -> str:
        r = self.rng.randrange(self.cum[-1])
        for name, c in zip(self.names, self.cum, strict=True):
            if r < c:
                return name
        raise AssertionError

    # --- generic damage ---------------------------------------------------------------
    def random_bytes(self) -> bytes:
        n = self.rng.randint(1, 300)
        data = bytearray(self.rng.getrandbits(8) for _ in range(n))
        if self.rng.random() < 0.5:  # start like a frame, so the parser takes it for one
            data[0] = self.rng.choice((M.PROTOCOL_MARKER_V2, M.PROTOCOL_MARKER_V1))
        return bytes(data)

    def damage(self, kind: str, packet: bytes) -> bytes:
        rng = self.rng
        if kind == "truncated":
            return packet[:rng.randrange(1, len(packet))]
        if kind == "garbage+packet":
            return self.random_bytes()[:rng.randint(1, 40)] + packet
        data = bytearray(packet)
        if kind == "badcrc":
            i = len(data) - rng.randint(1, 2)
            data[i] ^= rng.randint(1, 255)
            return bytes(data)
        flips = 1 if kind == "bitflip1" else rng.randint(2, 8)
        for bit in rng.sample(range(8 * len(data)), flips):
            data[bit // 8] ^= 1 << (bit % 8)
        out = bytes(data)
        if flips >= 4:  # CRC-16 catches every error of up to 3 bits; check the rest
            self._check.buf, self._check.buf_index = bytearray(), 0
            self._check.expected_length = M.HEADER_LEN_V1 + 2
            try:
                got = [m for m in (self._check.parse_buffer(out) or []) if m.get_type() != "BAD_DATA"]
            except Exception:  # noqa: BLE001 - only a check
                got = []
            if any(not m.get_type().startswith("UNKNOWN") for m in got):
                self.collisions.append(out.hex())
            elif got:
                self.unknown_ids += 1
        return out

    def f(self) -> float:
        return self.rng.choice(EXTREMES)

    def old_ts(self) -> int:
        """A timestamp already answered: the last one (a duplicate) or older."""
        return self.t_last if self.rng.random() < 0.5 else max(0, self.t_last - self.rng.randint(1, 5000))

    def far_ts(self) -> int:
        return min(self.t_last + self.rng.randint(2001, 10_000_000), 0xFFFFFFFF)

    def foreign_ids(self, avoid: tuple[int, int]) -> tuple[int, int]:
        r = self.rng.random()
        if r < 0.4:
            return (77, 1) if avoid == SIM_ID else (99, 1)
        if r < 0.6:
            return (avoid[0], self.rng.choice((0, 2, 190, 200)))  # right system, wrong component
        sysid = self.rng.randint(3, 254)
        return (sysid, self.rng.randint(0, 255))

    def datagram(self, valid, kind: str) -> bytes:
        """``valid()`` -> (message, ids) of the class's source packet; damaged as ``kind`` says."""
        if kind == "random":
            return self.random_bytes()
        msg, ids = valid()
        return self.damage(kind, self.packer.pack(msg, ids))


class SimFuzzer(Fuzzer):
    """The sim link: sensor-side datagrams to the autopilot, actuator-side to the bridge."""

    DAMAGE = ("random", "garbage+packet", "truncated", "bitflip1", "bitflipN", "badcrc")

    def sensor_msg(self, t_ms: int, extreme: bool):
        rng = self.rng
        kind = rng.random()
        if kind < 0.5:
            pitch = self.f() if extreme else rng.uniform(-0.3, 0.3)
            q = self.f() if extreme and rng.random() < 0.5 else rng.uniform(-0.5, 0.5)
            return M.MAVLink_attitude_message(t_ms, self.f() if extreme else 0.0, pitch, 0.0, 0.0, q, 0.0)
        if kind < 0.85:
            return M.MAVLink_scaled_pressure_message(t_ms, self.f() if extreme else rng.uniform(300, 1000),
                                                     self.f() if extreme else rng.uniform(0, 200),
                                                     rng.randint(-32768, 32767), 0)
        return M.MAVLink_vfr_hud_message(self.f(), self.f(), 0, 0, self.f(), self.f())

    def sensor_valid(self):
        """A sensor packet from the simulator's ids, plausible values, an old timestamp (for damage)."""
        return self.sensor_msg(self.old_ts(), extreme=False), SIM_ID

    def to_autopilot(self, kind: str) -> bytes:
        rng = self.rng
        if kind in self.DAMAGE:
            return self.datagram(self.sensor_valid, kind)
        if kind == "extreme_old_ts":  # NaN/Inf/extreme values from the simulator's ids, answered timestamps
            return self.packer.pack(self.sensor_msg(self.old_ts(), extreme=True), SIM_ID)
        if kind == "foreign_ids":  # plausible, in sequence, every type the decoder reads: wrong ids
            ids = self.foreign_ids(SIM_ID)
            r = rng.random()
            if r < 0.6:
                msg = self.sensor_msg(self.t_next, extreme=rng.random() < 0.3)
            elif r < 0.8:
                msg = M.MAVLink_heartbeat_message(M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0,
                                                  rng.randint(0, 3), M.MAV_STATE_ACTIVE, 3)
            else:
                msg = M.MAVLink_servo_output_raw_message(0, 0, 1500, rng.randint(0, 65535), 1500, 1500,
                                                         1500, 1500, 1500, 1500)
            return self.packer.pack(msg, ids)
        if kind == "timestamp":  # the simulator's ids, plausible values, old / duplicate / far-future times
            t = self.old_ts() if rng.random() < 0.6 else self.far_ts()
            msg = M.MAVLink_attitude_message(t, 0.0, rng.uniform(-0.3, 0.3), 0.0, 0.0, rng.uniform(-0.5, 0.5), 0.0)
            return self.packer.pack(msg, SIM_ID)
        raise KeyError(kind)

    def actuator_msg(self, time_usec: int, extreme: bool):
        rng = self.rng
        controls = [0.0] * 16
        if extreme:
            controls[CONTROL_U] = rng.choice((*EXTREMES, 1.5, -1.5, 1.0000001))
            for i in (CONTROL_DU, CONTROL_THETA_C, CONTROL_DTHETA_C):
                if rng.random() < 0.5:
                    controls[i] = self.f()
            if all(-1 <= controls[CONTROL_U] <= 1 and math.isfinite(c) for c in controls):
                controls[CONTROL_DU] = math.nan
        else:
            controls[CONTROL_U] = rng.uniform(-1.0, 1.0)
            controls[CONTROL_DU] = rng.uniform(-5.0, 5.0)
        return M.MAVLink_hil_actuator_controls_message(time_usec, controls, 0, 1)

    def answered_usec(self) -> int:
        """A time_usec that answers no new frame: old or duplicate, ahead, or not a whole ms."""
        r = self.rng.random()
        if r < 0.5:
            return self.old_ts() * 1000
        if r < 0.75:
            return (self.t_next + 16 * self.rng.randint(1, 1000)) * 1000
        return self.t_next * 1000 + self.rng.randint(1, 999)

    def to_bridge(self, kind: str) -> bytes:
        rng = self.rng
        if kind in self.DAMAGE:
            return self.datagram(lambda: (self.actuator_msg(self.answered_usec(), False), AP_ID), kind)
        if kind == "extreme":  # the autopilot's ids, answering the frame about to be sent, bad values
            return self.packer.pack(self.actuator_msg(self.t_next * 1000, True), AP_ID)
        if kind == "foreign_ids":  # a good answer to the frame about to be sent, from the wrong ids
            return self.packer.pack(self.actuator_msg(self.t_next * 1000, rng.random() < 0.2),
                                    self.foreign_ids(AP_ID))
        if kind == "timestamp":  # the autopilot's ids, good values, answering no new frame
            return self.packer.pack(self.actuator_msg(self.answered_usec(), False), AP_ID)
        raise KeyError(kind)

    def next(self) -> tuple[str, str, bytes]:
        """(class, "ap"|"br", datagram)."""
        name = self.pick()
        side, kind = name.split(":")
        self.sent[name] += 1
        return name, side, self.to_autopilot(kind) if side == "ap" else self.to_bridge(kind)

    def in_sequence_nan(self) -> bytes:
        """An ATTITUDE from the simulator's ids with exactly the next frame's time and NaN pitch: it is
        answered (held command) in place of the good frame, which then comes as a duplicate."""
        return self.packer.pack(M.MAVLink_attitude_message(self.t_next, 0.0, math.nan, 0.0, 0.0, 0.0, 0.0), SIM_ID)


class GcsFuzzer(Fuzzer):
    """The GCS link: everything to the autopilot's ground-station port."""

    def control_msg(self, allowed: bool):
        """A flight-changing request: valid (for foreign ids) or with bad values (for the allowed id)."""
        rng = self.rng
        r = rng.random()
        if r < 0.35:
            spec = rng.choice(PARAM_SPECS)
            if allowed:
                span = max(1.0, abs(spec.hi), abs(spec.lo))
                beyond = (spec.hi + span * rng.uniform(0.01, 10), spec.lo - span * rng.uniform(0.01, 10))
                value = rng.choice((*EXTREMES, *beyond))
                name = spec.name if rng.random() < 0.9 else rng.choice(("NO_SUCH_PARAM", "PTCH_LAMBDAX", "", "FS"))
            else:
                value, name = rng.uniform(spec.lo, spec.hi), spec.name
            return M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        if r < 0.55:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            custom = rng.choice([int(m) for m in Mode])
            if allowed:
                base, custom = rng.choice(((0, custom), (base, 7), (base, 0xFFFFFFFF), (base, rng.randint(3, 1 << 31))))
                if base and custom in {int(m) for m in Mode}:
                    custom = 99
            return M.MAVLink_set_mode_message(1, base, custom)
        if r < 0.75:
            if allowed:
                cmd = rng.choice((M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_SET_MESSAGE_INTERVAL, rng.randint(1, 65535)))
                if cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
                    cmd = 31999
                p1, p2 = self.f(), self.f()
            else:
                cmd = rng.choice((M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                  M.MAV_CMD_COMPONENT_ARM_DISARM))
                p1, p2 = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(rng.choice([int(m) for m in Mode]))
                if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                    p1, p2 = float(M.MAVLINK_MSG_ID_ATTITUDE), -1.0
            return M.MAVLink_command_long_message(1, 1, cmd, 0, p1, p2, self.f(), 0, 0, 0, 0)
        if r < 0.95:
            if allowed:
                q = rng.choice(([math.nan, 0, 0, 0], [0, 0, 0, 0], [math.inf, 0, 1, 0], [F32_MAX, F32_MAX, 0, 0],
                                [1e-30, 0, 1e-30, 0]))
                rate, mask = (math.nan, 0) if rng.random() < 0.3 else (0.0, M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
                if q[0] == 1e-30 or q == [F32_MAX, F32_MAX, 0, 0]:  # valid-looking norm: reject by mask or rate
                    rate, mask = (math.nan, 0)
            else:
                half = rng.uniform(-0.7, 0.7)
                q, rate, mask = [math.cos(half), 0, math.sin(half), 0], rng.uniform(-1, 1), 0
            return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, 0.0, rate, 0.0, 0.0)
        return M.MAVLink_mission_clear_all_message(1, 1, 0) if not allowed else \
            M.MAVLink_mission_count_message(1, 1, rng.randint(0, 65535), 0)

    def read_only_msg(self):
        rng = self.rng
        r = rng.random()
        if r < 0.25:
            return M.MAVLink_param_request_read_message(1, 1, rng.choice(PARAM_SPECS).name.encode(),
                                                        rng.choice((-1, rng.randint(-32768, 32767))))
        if r < 0.5:
            msg_id = rng.choice((0, 1, 30, 74, 83, 36, 251, 12345, 65535))
            return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        if r < 0.65:
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        if r < 0.8:
            return M.MAVLink_mission_request_list_message(1, 1, rng.randint(0, 3))
        if r < 0.98:
            payload = [rng.getrandbits(8) for _ in range(251)]
            return M.MAVLink_file_transfer_protocol_message(0, 1, 1, payload)
        return M.MAVLink_param_request_list_message(1, 1)  # answered with every parameter: rare

    def damage_source(self):
        """What the damage classes start from: never a request the flight would legitimately take
        (an intact copy survives in "garbage+packet")."""
        if self.rng.random() < 0.3:
            return self.control_msg(True), GCS_ID
        return self.control_msg(False), self.foreign_gcs_ids()

    def foreign_gcs_ids(self) -> tuple[int, int]:
        """Ids that may not control: 255 with another component is still the allowed system id."""
        ids = self.foreign_ids(GCS_ID)
        return (254, ids[1]) if ids[0] == GCS_ID[0] else ids

    def any_ids(self) -> tuple[int, int]:
        return GCS_ID if self.rng.random() < 0.3 else self.foreign_ids(GCS_ID)

    def next(self) -> tuple[str, str, bytes]:
        rng = self.rng
        name = self.pick()
        self.sent[name] += 1
        if name in SimFuzzer.DAMAGE:
            data = self.datagram(self.damage_source, name)
        elif name == "foreign_control":
            data = self.packer.pack(self.control_msg(False), self.foreign_gcs_ids())
        elif name == "allowed_bad_values":
            data = self.packer.pack(self.control_msg(True), GCS_ID)
        elif name == "not_for_us":  # a valid flight-changing request from 255, for another system
            msg = self.control_msg(False)
            msg.target_system = rng.choice((2, 7, 42, 254))
            data = self.packer.pack(msg, GCS_ID)
        elif name == "read_only":
            data = self.packer.pack(self.read_only_msg(), self.any_ids())
        else:
            raise KeyError(name)
        return name, "gcs", data

    def probe(self) -> bytes:
        return self.packer.pack(M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0), GCS_ID)


class Replies:
    """A fuzz socket: sends, and drains (counting by type) whatever the peer sends back to it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.types: Counter[str] = Counter()
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self.sent = 0
        self.send_errors = 0

    def send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def drain(self, parse: bool, limit: int = 10_000) -> None:
        for _ in range(limit):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return
            if parse:
                p = self._parser
                p.buf, p.buf_index, p.expected_length = bytearray(), 0, M.HEADER_LEN_V1 + 2
                for m in p.parse_buffer(data) or []:
                    self.types[m.get_type()] += 1

    def close(self) -> None:
        self.sock.close()


class FuzzBridge(Bridge):
    """The bridge with K fuzz datagrams sent before each sensor frame."""

    def __init__(self, *args, plan: dict, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.plan = plan
        self.ap_addr = None
        self.frames_total = self.scenario.n_frames + 1
        self._k = 0
        self.sent_fuzz = 0
        self.in_seq_frames: set[int] = set()
        self.fuzz_s = 0.0

    def _send_frame(self):
        t0 = time.perf_counter()
        p, w = self.plan, self.world
        k = w.frame_index
        n = p["n"]
        # Nothing before frame 0: with no frame answered yet, an "old" timestamp would be frame 0's own.
        slots = self.frames_total - 1
        count = n * k // slots - n * (k - 1) // slots if k > 0 else 0
        fz: Fuzzer = p["fuzzer"]
        fz.t_next = w.sensor_frame_time_ms()
        fz.t_last = self.actuators.sent_ms if self.actuators.sent_ms is not None else max(0, fz.t_next - 16)
        if p["link"] != "gcs":
            ap, br = p["ap_sock"], p["br_sock"]
            for _ in range(count):
                _, side, data = fz.next()
                if side == "ap":
                    ap.send(data, self.ap_addr)
                else:
                    br.send(data, (HOST, p["sim_port"]))
            if k == p.get("probe_at"):
                ap.send(PROBES[p["link"]](fz), self.ap_addr)
            if k in p["in_seq_at"]:
                ap.send(fz.in_sequence_nan(), self.ap_addr)
                self.in_seq_frames.add(k)
            ap.drain(False)
            br.drain(False)
        else:
            g = p["gcs_sock"]
            for _ in range(count):
                _, _, data = fz.next()
                g.send(data, (HOST, p["gcs_port"]))
                self.sent_fuzz += 1
                if self.sent_fuzz % PROBE_EVERY == 0:
                    g.send(fz.probe(), (HOST, p["gcs_port"]))
                    p["probes"] += 1
            g.drain(True)
        self.fuzz_s += time.perf_counter() - t0
        return super()._send_frame()


PROBES = {
    "probe:ahead": lambda fz: fz.packer.pack(
        M.MAVLink_attitude_message(fz.t_next + 1, 0.0, math.nan, 0.0, 0.0, 0.0, 0.0), SIM_ID),
    "probe:servo_report": lambda fz: fz.packer.pack(
        M.MAVLink_servo_output_raw_message(0, 0, 1500, 1500, 1500, 1500, 1500, 1500, 1500, 1500), SIM_ID),
}
"""One datagram from the simulator's ids, once, in a flight of its own (the sim link cannot tell it from
the simulator): an ATTITUDE 1 ms after the frame about to be sent, NaN pitch; a SERVO_OUTPUT_RAW
saying the servo applies no command (time_usec 0), in a datagram of its own."""
PROBE_FRAME = 260
"""Not a frame that carries the simulator's own 10 Hz servo report (which would overwrite the probe's)."""
PROBE_DURATION_S = 8.0


def udp_rcvbuf_errors() -> int | None:
    """System-wide UDP receive-buffer drops (/proc/net/snmp): a full socket buffer, not the link."""
    try:
        lines = [ln.split() for ln in Path("/proc/net/snmp").read_text().splitlines() if ln.startswith("Udp:")]
        return int(lines[1][lines[0].index("RcvbufErrors")])
    except (OSError, ValueError, IndexError):
        return None


def _ramping_in(theta_c: float, prev_theta_c: float) -> bool:
    """Beyond PTCH_CMD_MAX a command is in bounds at engagement (from standby's 0 it is the
    measured pitch) or while it closes on the bound at PTCH_CMD_RATE (autopilot/loop/pitch_loop.py)."""
    return prev_theta_c == 0.0 or abs(theta_c) <= abs(prev_theta_c) + EPS


def check_actuators(tlog: Path) -> dict:
    """Every HIL_ACTUATOR_CONTROLS and SERVO_OUTPUT_RAW the autopilot sent on the sim link, checked."""
    cmd_max = PARAM_BY_NAME["PTCH_CMD_MAX"].default + EPS
    rate_max = PARAM_BY_NAME["PTCH_CMD_RATE"].default + EPS
    out = {"actuator_frames": 0, "out_of_range": 0, "non_finite": 0, "theta_c_out_of_bounds": 0,
           "pwm_frames": 0, "pwm_out_of_range": 0, "examples": []}
    sent: Counter[bytes] = Counter()
    received_att: Counter[bytes] = Counter()
    prev_theta_c = 0.0
    for _, msg in iter_records(tlog, types=("HIL_ACTUATOR_CONTROLS", "SERVO_OUTPUT_RAW", "ATTITUDE")):
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if kind == "ATTITUDE":
            if ids == SIM_ID:
                received_att[bytes(msg.get_msgbuf())] += 1
            continue
        if ids != AP_ID:
            continue
        if kind == "SERVO_OUTPUT_RAW":
            out["pwm_frames"] += 1
            if not 1000 <= msg.servo2_raw <= 2000:
                out["pwm_out_of_range"] += 1
            continue
        sent[bytes(msg.get_msgbuf())] += 1
        out["actuator_frames"] += 1
        c = msg.controls
        vals = (c[CONTROL_U], c[CONTROL_DU], c[CONTROL_THETA_C], c[CONTROL_DTHETA_C])
        if not all(math.isfinite(v) for v in vals):
            out["non_finite"] += 1
        elif not -1.0 <= c[CONTROL_U] <= 1.0:
            out["out_of_range"] += 1
        elif (abs(c[CONTROL_THETA_C]) > cmd_max and not _ramping_in(c[CONTROL_THETA_C], prev_theta_c)
              or abs(c[CONTROL_DTHETA_C]) > rate_max):
            out["theta_c_out_of_bounds"] += 1
        else:
            prev_theta_c = c[CONTROL_THETA_C]
            continue
        prev_theta_c = c[CONTROL_THETA_C]
        if len(out["examples"]) < 5:
            out["examples"].append({"time_usec": msg.time_usec, "controls": list(vals)})
    return out, sent, received_att


def bridge_tlog(tlog: Path) -> tuple[Counter, Counter]:
    """(real ATTITUDE packets the bridge sent, HIL_ACTUATOR_CONTROLS from 1:1 it received)."""
    sent: Counter[bytes] = Counter()
    received: Counter[bytes] = Counter()
    for _, msg in iter_records(tlog, types=("ATTITUDE", "HIL_ACTUATOR_CONTROLS")):
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "ATTITUDE" and ids == SIM_ID:
            sent[bytes(msg.get_msgbuf())] += 1
        elif msg.get_type() == "HIL_ACTUATOR_CONTROLS" and ids == AP_ID:
            received[bytes(msg.get_msgbuf())] += 1
    return sent, received


def read_params(port: int, timeout_s: float = 3.0) -> dict[str, float]:
    """PARAM_REQUEST_LIST from 255:190 over the GCS link: every parameter's value now."""
    link = Link(f"udpout:{HOST}:{port}", *GCS_ID)
    try:
        link.send(M.MAVLink_param_request_list_message(1, 1))
        values: dict[str, float] = {}
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(values) < len(PARAM_SPECS):
            if link.wait(0.05):
                for m in link.recv_all():
                    if m.get_type() == "PARAM_VALUE":
                        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
                        values[pid.rstrip("\0")] = wire_value(m.param_value, m.param_type)
        return values
    finally:
        link.close()


def fly(link_kind: str, n: int, duration_s: float, seed: int, out: Path, in_seq: int) -> dict:
    """One flight with ``n`` fuzz datagrams on ``link_kind`` ("sim", "gcs" or "clean")."""
    out.mkdir(parents=True, exist_ok=True)
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    ap_log = out / "autopilot.log"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    ap = subprocess.Popen([sys.executable, "-m", "tools.cli", "autopilot", "--sim", f"udpout:{HOST}:{sim_port}",
                           "--gcs", f"udpin:{HOST}:{gcs_port}", "--exit-idle", "5", "--tlog-dir", str(out)],
                          cwd=ROOT, env=env, stderr=open(ap_log, "w"), stdout=subprocess.DEVNULL)  # noqa: SIM115
    scenario = Scenario(duration_s=duration_s)
    world = SimWorld(get_point("a"), 1, "paper-mc", seed, x0=scenario.initial_state()[None, :], keep_log=False)
    link = Link(f"udpin:{HOST}:{sim_port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID, TlogWriter(out / "bridge.tlog"),
                "sim", peers={AP_ID[0]})
    texts: list[str] = []
    true_log = TrueStateLog(out / "true_state.csv")
    frames_total = scenario.n_frames + 1
    rng = random.Random(seed * 7919 + 1)
    plan = {"link": link_kind, "n": n if link_kind != "clean" else 0, "sim_port": sim_port, "gcs_port": gcs_port,
            "probes": 0,
            "in_seq_at": set(rng.sample(range(frames_total // 4, frames_total), in_seq)) if link_kind == "sim"
            else set()}
    if link_kind == "gcs":
        plan["fuzzer"] = GcsFuzzer(seed, GCS_CLASSES)
        plan["gcs_sock"] = Replies()
    else:
        plan["fuzzer"] = SimFuzzer(seed, SIM_CLASSES)
        plan["ap_sock"], plan["br_sock"] = Replies(), Replies()
    if link_kind.startswith("probe"):
        plan["probe_at"] = PROBE_FRAME
    bridge = FuzzBridge(link, world, scenario, true_log=true_log, log=texts.append, plan=plan,
                        answer_timeout_s=3.0 if link_kind.startswith("probe") else 10.0)
    rec: dict = {"link": link_kind, "datagrams": plan["n"], "duration_s": duration_s, "frames": frames_total}
    drops0 = udp_rcvbuf_errors()
    t0 = time.monotonic()
    try:
        bridge.wait_for_autopilot(30.0)
        bridge.ap_addr = next(iter(link.conn.clients))
        bridge.run()
        rec["bridge_error"] = None
    except BridgeError as exc:
        rec["bridge_error"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - a crash of the bridge is a finding, reported
        rec["bridge_error"] = f"{type(exc).__name__}: {exc}"
    rec["wall_s"] = time.monotonic() - t0
    if rec["bridge_error"]:
        print(f"{link_kind}: bridge stopped: {rec['bridge_error']}", file=sys.stderr, flush=True)
    rec["fuzz_gen_s"] = bridge.fuzz_s
    end = time.monotonic() + 0.3  # late answers still on their way: take them (counted, refused as repeats)
    while time.monotonic() < end:
        if link.wait(0.05):
            bridge._take_commands()
    true_log.close()
    link.close()
    rec["params_after"] = read_params(gcs_port)
    try:
        rc = ap.wait(60)
    except subprocess.TimeoutExpired:
        ap.kill()
        rc = ap.wait()
        rec["autopilot_hung"] = True
    drops1 = udp_rcvbuf_errors()
    for key in ("ap_sock", "br_sock", "gcs_sock"):
        if key in plan:
            plan[key].drain(key == "gcs_sock")
            plan[key].close()
    log_text = ap_log.read_text()
    rec["autopilot_exit"] = rc
    rec["autopilot_traceback"] = "Traceback" in log_text
    final = [ln for ln in log_text.splitlines() if "sensor frames" in ln]
    rec["autopilot_final_line"] = final[-1] if final else None
    s = bridge.stats
    rec.update(frames_flown=s.frames, resends=s.resends, bridge_commands=s.commands, bridge_refused=dict(s.refused),
               in_sequence_nan=len(bridge.in_seq_frames),
               first_in_sequence_nan_frame=min(bridge.in_seq_frames, default=None),
               udp_rcvbuf_drops=None if drops0 is None else drops1 - drops0)
    rec["failsafes"] = sum("mode FAILSAFE" in t for t in texts)
    rec["autopilot_texts"] = texts[:20]
    fz: Fuzzer = plan["fuzzer"]
    rec["classes"] = dict(sorted(fz.sent.items()))
    rec["crc_collisions"] = fz.collisions[:20]
    rec["crc_collision_count"] = len(fz.collisions)
    rec["unknown_id_packets"] = fz.unknown_ids
    if link_kind == "gcs":
        g = plan["gcs_sock"]
        rec["probes"] = plan["probes"]
        rec["probe_answers"] = g.types.get("AUTOPILOT_VERSION", 0)
        rec["gcs_replies"] = dict(g.types.most_common(12))
    checks, ap_sent, ap_recv_att = check_actuators(out / "autopilot-sim.tlog")
    rec["actuator_check"] = checks
    br_sent_att, br_recv_hil = bridge_tlog(out / "bridge.tlog")
    rec["sensor_frames_lost"] = sum((br_sent_att - ap_recv_att).values())
    rec["actuator_frames_lost"] = sum((ap_sent - br_recv_hil).values())
    rec["real_sensor_sends"] = sum(br_sent_att.values())
    log = read_true_log(out / "true_state.csv")
    if log["frame"].size > 10 * 64:
        rec["rms_e_deg"] = true_log_metrics(log, scenario.engage_s).summary()["rms_error_deg"]["mean"]
    else:
        rec["rms_e_deg"] = None
    return rec


def compare(rec: dict, clean: dict, clean_csv: bytes, csv: bytes) -> None:
    """Frames of the true-state log equal to the undisturbed flight's, and where they first differ."""
    a, b = clean_csv.splitlines(), csv.splitlines()
    first = next((i - 1 for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), None)
    rec["true_log_identical"] = a == b
    if first is None and len(a) != len(b):
        first = min(len(a), len(b)) - 1
    rec["first_frame_differing"] = first
    rec["rms_e_clean_deg"] = clean["rms_e_deg"]


def summarise_refused(reasons: dict[str, int]) -> dict[str, int]:
    """The bridge's refusals with every foreign id folded into one line."""
    out: Counter[str] = Counter()
    for reason, n in reasons.items():
        key = reason
        if reason.startswith("from ") and not reason.startswith(("from 99:1,", "from 1:")):
            key = "from other ids, not the autopilot"
        out[key] += n
    return dict(out.most_common())


def describe(rec: dict) -> str:
    c = rec["actuator_check"]
    crash = (rec["autopilot_exit"] != 0) + bool(rec["autopilot_traceback"]) + bool(rec["bridge_error"]) \
        + bool(rec.get("autopilot_hung"))
    lost = rec["sensor_frames_lost"] + rec["actuator_frames_lost"]
    per = lost / rec["datagrams"] if rec["datagrams"] else 0.0
    lines = [
        f"== {rec['link']} link: {rec['datagrams']:,} fuzzed datagrams, {rec['frames_flown']}/{rec['frames']} frames "
        f"({rec['duration_s']:g} s simulated), {rec['wall_s']:.1f} s wall "
        f"({rec['datagrams'] / max(rec['wall_s'], 1e-9):,.0f} datagrams/s; generating them {rec['fuzz_gen_s']:.1f} s)",
        f"  crashes: {crash}  (autopilot exit {rec['autopilot_exit']}, traceback {rec['autopilot_traceback']}, "
        f"bridge error {rec['bridge_error']!r})",
        f"  actuator frames emitted {c['actuator_frames']}: out of range {c['out_of_range']}, non-finite "
        f"{c['non_finite']}, theta_c beyond PTCH_CMD_* {c['theta_c_out_of_bounds']}; PWM {c['pwm_frames']}, "
        f"out of range {c['pwm_out_of_range']}",
        f"  good frames lost: sensor {rec['sensor_frames_lost']}, actuator {rec['actuator_frames_lost']} "
        f"({per:.2e} per bad datagram); bridge resends {rec['resends']}; displaced by in-sequence NaN frames "
        f"{rec['in_sequence_nan']}; kernel UDP buffer drops {rec['udp_rcvbuf_drops']}",
        f"  failsafes: {rec['failsafes']}; RMS e [5, 10] s: {rec['rms_e_deg']} deg (undisturbed "
        f"{rec.get('rms_e_clean_deg')} deg); true-state log identical to undisturbed: {rec.get('true_log_identical')}"
        f" (first differing frame {rec.get('first_frame_differing')}, first in-sequence NaN frame "
        f"{rec['first_in_sequence_nan_frame']})",
        f"  autopilot: {rec['autopilot_final_line']}",
        f"  bridge refused: {summarise_refused(rec['bridge_refused'])}",
        f"  corrupted datagrams that still parse: {rec['crc_collision_count']} as a known message (CRC-16 "
        f"collision), {rec['unknown_id_packets']} as an unknown id (pymavlink cannot check their CRC)",
    ]
    if rec["link"] == "gcs":
        lines.append(f"  good GCS requests: {rec['probes']} sent, {rec['probe_answers']} answered; "
                     f"replies {rec['gcs_replies']}")
    changed = {k: v for k, v in rec["params_after"].items()
               if k in PARAM_BY_NAME and abs(v - float(PARAM_BY_NAME[k].default)) > 1e-6 * max(1.0, abs(v))}
    lines.append(f"  parameters read back: {len(rec['params_after'])}, changed from defaults: {changed or 'none'}")
    lines.append(f"  classes: {rec['classes']}")
    if c["examples"]:
        lines.append(f"  DEFECT examples: {c['examples']}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datagrams", type=int, default=1_000_000, help="fuzzed datagrams per link")
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds of each flight")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--links", default="sim,gcs")
    ap.add_argument("--in-sequence", type=int, default=16,
                    help="sim link: in-sequence NaN ATTITUDE frames from the simulator's ids (each displaces one)")
    ap.add_argument("--no-probes", action="store_true", help="skip the two one-datagram probe flights")
    ap.add_argument("--out", type=Path, default=Path("out/bench_reliability"))
    ap.add_argument("--json", type=Path)
    ap.add_argument("--case", choices=("fuzz", "flood", "restart"), default="fuzz",
                    help="fuzz (the default, above); flood or restart (bench/reliability_cases.py)")
    args = ap.parse_args()
    if Path(autopilot.__file__).resolve().parents[1] != ROOT:
        print(f"bench_reliability: imports resolve to {Path(autopilot.__file__).parents[1]}, not {ROOT}: "
              "run `python -m bench.bench_reliability` from the repository root", file=sys.stderr)
        return 2
    if args.case != "fuzz":
        from bench.reliability_cases import autopilot_restart_case, flood_case, restart_case

        res = (flood_case(args.out / "flood") if args.case == "flood" else
               {"simulator": restart_case(args.out / "restart"),
                "autopilot": autopilot_restart_case(args.out / "autopilot_restart")})
        if args.json:
            args.json.write_text(json.dumps(res, indent=2, default=str) + "\n")
        return 0
    t0 = time.monotonic()
    clean = fly("clean", 0, args.duration, args.seed, args.out / "clean", 0)
    clean_csv = (args.out / "clean" / "true_state.csv").read_bytes()
    print(f"undisturbed flight: {clean['frames_flown']} frames in {clean['wall_s']:.1f} s, "
          f"RMS e {clean['rms_e_deg']} deg, "
          f"resends {clean['resends']}, failsafes {clean['failsafes']}", flush=True)
    results = {"clean": clean, "seed": args.seed, "nproc": os.cpu_count()}
    for kind in [k.strip() for k in args.links.split(",") if k.strip()]:
        rec = fly(kind, args.datagrams, args.duration, args.seed, args.out / kind, args.in_sequence)
        compare(rec, clean, clean_csv, (args.out / kind / "true_state.csv").read_bytes())
        results[kind] = rec
        print(describe(rec), flush=True)
    if not args.no_probes:
        for kind in PROBES:
            rec = fly(kind, 0, PROBE_DURATION_S, args.seed, args.out / kind.replace(":", "_"), 0)
            results[kind] = rec
            print(f"== {kind} (one datagram at frame {PROBE_FRAME}, {PROBE_DURATION_S:g} s flight): frames flown "
                  f"{rec['frames_flown']}/{rec['frames']}, bridge error {rec['bridge_error']!r}, failsafes "
                  f"{rec['failsafes']}, texts {rec['autopilot_texts'][1:4]}", flush=True)
    results["total_wall_s"] = time.monotonic() - t0
    print(f"total wall time {results['total_wall_s']:.1f} s", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A stand-in for an ArduPilot flight log, written with pymavlink's ardupilotmega dialect.

There is no real ArduPilot log in the repository. This one has what makes such logs hard for a
reader of ``common`` alone: ArduPilot's own messages (AHRS, AHRS2, HWSTATUS, MEMINFO, SIMSTATE,
RANGEFINDER, WIND, BATTERY2, MOUNT_STATUS, ...) among common ones, two components of the vehicle
(the autopilot and a gimbal) and a ground station, each stream with its own sequence numbers and
known gaps (one across the 255 -> 0 wrap), and optionally a record of an id no dialect here knows.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as apm

T0_S = 1_700_000_000.0
ARDUPILOT_ONLY = ("AHRS", "AHRS2", "HWSTATUS", "MEMINFO", "SIMSTATE", "RANGEFINDER", "WIND", "BATTERY2",
                  "AHRS3", "EKF_STATUS_REPORT", "SENSOR_OFFSETS", "AIRSPEED_AUTOCAL")
"""Messages of ardupilotmega that are not in common (all have ids below 256)."""
COMMON = ("ATTITUDE", "VFR_HUD", "SYS_STATUS", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW")
UNKNOWN_ID = 60_000
GAPS = {(1, 1): {40: 3, 300: 5, 520: 1}, (1, 154): {10: 2}, (255, 190): {5: 4}}
"""Per (sysid, compid): after how many packets of that stream, how many sequence numbers are skipped."""


@dataclass
class ArduPilotLog:
    path: Path
    packets: dict[tuple[int, int], list[bytes]] = field(default_factory=dict)
    """Per (sysid, compid), the packets in file order."""
    counts: dict[str, int] = field(default_factory=dict)

    def lost(self, source: tuple[int, int]) -> int:
        return sum(GAPS.get(source, {}).values())

    def of_system(self, sysid: int) -> list[bytes]:
        return [p for (s, _), ps in self.packets.items() if s == sysid for p in ps]


def _zeros(cls):
    args = []
    for name in cls.fieldnames:
        n = cls.array_lengths[cls.fieldnames.index(name)] if hasattr(cls, "array_lengths") else 0
        kind = cls.fieldtypes[cls.fieldnames.index(name)]
        zero = b"" if kind == "char" else 0
        args.append([0] * n if n and kind != "char" else zero)
    return cls(*args)


def _message(name: str, k: int):
    cls = apm.mavlink_map[next(i for i, c in apm.mavlink_map.items() if c.msgname == name)]
    msg = _zeros(cls)
    if name == "HEARTBEAT":
        msg.type, msg.autopilot = apm.MAV_TYPE_FIXED_WING, apm.MAV_AUTOPILOT_ARDUPILOTMEGA
        msg.base_mode = apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | apm.MAV_MODE_FLAG_SAFETY_ARMED
        msg.custom_mode, msg.system_status, msg.mavlink_version = 10, apm.MAV_STATE_ACTIVE, 3
    elif name == "ATTITUDE":
        msg.time_boot_ms, msg.pitch = 10 * k, 0.01 * (k % 50)
    return msg


def build(path: Path, n_cycles: int = 60, unknown: bool = False) -> ArduPilotLog:
    """Write the log: ``n_cycles`` rounds of the vehicle's messages (17 autopilot packets, one of the
    gimbal), a ground-station heartbeat every fifth round; ``unknown``: one record of an unknown id
    from the autopilot every tenth round (in its sequence)."""
    log = ArduPilotLog(path)
    mavs = {src: apm.MAVLink(None, srcSystem=src[0], srcComponent=src[1]) for src in GAPS}
    sent = dict.fromkeys(GAPS, 0)
    out = bytearray()
    t_s = T0_S

    def put(src: tuple[int, int], packet: bytes, name: str) -> None:
        nonlocal t_s
        t_s += 0.002
        out.extend(struct.pack(">Q", int(t_s * 1e6)) + packet)
        log.packets.setdefault(src, []).append(packet)
        log.counts[name] = log.counts.get(name, 0) + 1

    def send(src: tuple[int, int], name: str, k: int) -> None:
        mav = mavs[src]
        packet = bytes(_message(name, k).pack(mav))
        put(src, packet, name)
        sent[src] += 1
        mav.seq = (mav.seq + 1 + GAPS[src].get(sent[src], 0)) % 256  # pack() leaves seq to send()

    for k in range(n_cycles):
        for name in ("HEARTBEAT", *COMMON, *ARDUPILOT_ONLY):
            send((1, 1), name, k)
        send((1, 154), "MOUNT_STATUS", k)
        if k % 5 == 0:
            send((255, 190), "HEARTBEAT", k)
        if unknown and k % 10 == 9:
            mav = mavs[(1, 1)]
            payload = bytes(range(12))
            header = bytes([0xFD, len(payload), 0, 0, mav.seq, 1, 1]) + UNKNOWN_ID.to_bytes(3, "little")
            put((1, 1), header + payload + b"\x12\x34", f"UNKNOWN_{UNKNOWN_ID}")
            mav.seq = (mav.seq + 1) % 256
            sent[(1, 1)] += 1
    path.write_bytes(bytes(out))
    return log

"""A stand-in for an ArduPilot flight log, written with pymavlink's ardupilotmega dialect.

There is no real ArduPilot log in the repository. This one has what makes such logs hard for a
reader of ``common`` alone: ArduPilot's own messages (AHRS, AHRS2, HWSTATUS, MEMINFO, SIMSTATE,
RANGEFINDER, WIND, BATTERY2, MOUNT_STATUS, ...) among common ones, two components of the vehicle
(the autopilot and a gimbal) and a ground station, each stream with its own sequence numbers and
known gaps (one across the 255 -> 0 wrap), and optionally a record of an id no dialect here knows.

Flights (``build_flight``) of three kinds of vehicle: an ArduPlane, a quadplane that takes off and
lands in Q-modes, and an ArduSub; and a link that really loses packets (``build_lossy``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as apm

T0_S = 1_700_000_000.0
ARDUPILOT_ONLY = ("AHRS", "AHRS2", "HWSTATUS", "MEMINFO", "SIMSTATE", "RANGEFINDER", "WIND", "BATTERY2",
                  "AHRS3", "EKF_STATUS_REPORT", "SENSOR_OFFSETS", "AIRSPEED_AUTOCAL")
"""Messages of ardupilotmega that are not in common (all have ids below 256)."""
COMMON = ("ATTITUDE", "VFR_HUD", "SYS_STATUS", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW")
UNKNOWN_ID = 61_000  # in no dialect of pymavlink's all
GAPS = {(1, 1): {40: 3, 300: 5, 520: 1}, (1, 154): {10: 2}, (255, 190): {5: 4}}
"""Per (sysid, compid): after how many packets of that stream, how many sequence numbers are skipped."""


@dataclass
class ArduPilotLog:
    path: Path
    packets: dict[tuple[int, int], list[bytes]] = field(default_factory=dict)
    """Per (sysid, compid), the packets in file order."""
    counts: dict[str, int] = field(default_factory=dict)
    dropped: dict[tuple[int, int], int] = field(default_factory=dict)
    """Per (sysid, compid), the sequence numbers skipped: packets sent and not in the log."""

    def lost(self, source: tuple[int, int]) -> int:
        return self.dropped.get(source, 0)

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


def _message(name: str, k: int, sysid: int = 1):
    """Message ``name`` of round ``k``; a HEARTBEAT is a ground station's from system 255, else ArduPlane's."""
    cls = apm.mavlink_map[next(i for i, c in apm.mavlink_map.items() if c.msgname == name)]
    msg = _zeros(cls)
    if name == "HEARTBEAT" and sysid == 255:
        msg.type, msg.autopilot, msg.mavlink_version = apm.MAV_TYPE_GCS, apm.MAV_AUTOPILOT_INVALID, 3
    elif name == "HEARTBEAT":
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
    log = ArduPilotLog(path, dropped={src: sum(gaps.values()) for src, gaps in GAPS.items()})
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
        packet = bytes(_message(name, k, src[0]).pack(mav))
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


HOLDS = apm.MAV_MODE_FLAG_STABILIZE_ENABLED
MANUAL_INPUT = apm.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
NAVIGATES = apm.MAV_MODE_FLAG_GUIDED_ENABLED | apm.MAV_MODE_FLAG_STABILIZE_ENABLED | apm.MAV_MODE_FLAG_AUTO_ENABLED
PLANE_MODES = ((0.0, 0, MANUAL_INPUT, False),           # MANUAL, disarmed on the ground
               (10.0, 0, MANUAL_INPUT, True),           # MANUAL, armed: the pilot flies
               (20.0, 5, MANUAL_INPUT | HOLDS, True),   # FBWA
               (40.0, 10, NAVIGATES, True),             # AUTO
               (60.0, 0, MANUAL_INPUT, True))           # MANUAL again
"""(from s, ArduPlane custom_mode, base_mode flags, armed): the modes as ArduPlane reports them."""
PLANE_PARAMS = {"SERVO2_FUNCTION": 19.0, "SERVO2_MIN": 1100.0, "SERVO2_MAX": 1900.0, "SERVO2_TRIM": 1500.0,
                "SERVO2_REVERSED": 1.0, "SERVO3_FUNCTION": 70.0}
"""The elevator on output 2, reversed, with a 1100-1900 us range (channel 3 is the throttle)."""
QUADPLANE_MODES = ((0.0, 17, MANUAL_INPUT | HOLDS, False),  # QSTABILIZE, disarmed on the ground
                   (5.0, 18, MANUAL_INPUT | HOLDS, True),   # QHOVER: the vertical take-off
                   (15.0, 5, MANUAL_INPUT | HOLDS, True),   # FBWA: transition, wing-borne
                   (35.0, 10, NAVIGATES, True),             # AUTO
                   (55.0, 20, NAVIGATES, True))             # QLAND: the vertical landing
"""An ArduPlane quadplane's flight: it hovers in its Q-modes (17-23) and flies as a plane between."""
HOVER_PITCH_OFF_DEG = 8.0
"""How far from NAV_CONTROLLER_OUTPUT's nav_pitch (the fixed-wing loop's) the quadplane holds its
nose while its multicopter controller flies it: what a report judging QLAND measured as error."""
SUB_MODES = ((0.0, 19, MANUAL_INPUT | HOLDS, False),  # MANUAL (ArduSub sets STABILIZE_ENABLED in it)
             (10.0, 0, MANUAL_INPUT | HOLDS, True),   # STABILIZE
             (30.0, 2, MANUAL_INPUT | HOLDS, True),   # ALT_HOLD (depth hold)
             (50.0, 19, MANUAL_INPUT | HOLDS, True))  # MANUAL
"""An ArduSub dive: the modes as ArduSub reports them (pymavlink's ``mode_mapping_sub``)."""
SUB_PARAMS = {f"SERVO{n}_FUNCTION": 32.0 + n for n in range(1, 9)}
"""ArduSub's eight thrusters, Motor1..Motor8 (SERVOn_FUNCTION 33..40): no elevator, so a reader
looking for one takes output 2, a thruster."""
WATER_HPA = 1013.0 + 5.0 * 98.1
"""The pressure 5 m under water, what ArduSub's depth sensor reports in SCALED_PRESSURE."""


@dataclass(frozen=True)
class Flight:
    """A kind of vehicle's flight for ``build_flight``."""

    mav_type: int = apm.MAV_TYPE_FIXED_WING
    modes: tuple = PLANE_MODES
    params: dict = field(default_factory=lambda: dict(PLANE_PARAMS))
    press_hpa: tuple[float, float] = (1013.0, 3.8)
    """SCALED_PRESSURE (press_abs, press_diff): 25 m/s near sea level for a plane."""
    off_modes: frozenset[int] = frozenset()
    """custom_modes in which the pitch is ``HOVER_PITCH_OFF_DEG`` off the nav pitch."""


PLANE = Flight()
QUADPLANE = Flight(apm.MAV_TYPE_VTOL_QUADROTOR, QUADPLANE_MODES, off_modes=frozenset(range(17, 24)))
SUB = Flight(apm.MAV_TYPE_SUBMARINE, SUB_MODES, dict(SUB_PARAMS), (WATER_HPA, 0.0),
             off_modes=frozenset(range(0, 20)))


def plane_pitch(t_s: float) -> tuple[float, float]:
    """(theta_c, theta) in rad: a 4 deg target flown with a 0.5 deg error that dies out."""
    theta_c = math.radians(4.0 + 2.0 * math.sin(0.3 * t_s))
    return theta_c, theta_c + math.radians(0.5) * math.exp(-0.2 * (t_s % 20.0))


def build_flight(path: Path, duration_s: float = 70.0, rate_hz: float = 10.0, flight: Flight = PLANE) -> None:
    """An ArduPilot flight at ``rate_hz`` (default an ArduPlane's): the modes of ``flight.modes``,
    the parameters of ``flight.params`` (PARAM_VALUE, as a ground station's parameter download logs
    them), ATTITUDE, NAV_CONTROLLER_OUTPUT, SCALED_PRESSURE, VFR_HUD and output 2's
    SERVO_OUTPUT_RAW: PWM = trim - 400 us x u / 0.446 rad (reversed), u = -2 x (theta - theta_c)."""
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()

    def put(t_s: float, msg) -> None:
        out.extend(struct.pack(">Q", int((T0_S + t_s) * 1e6)) + bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256

    for i, (name, value) in enumerate(flight.params.items()):
        put(0.001 * i, apm.MAVLink_param_value_message(name.encode(), value, apm.MAV_PARAM_TYPE_REAL32,
                                                       len(flight.params), i))
    n = int(duration_s * rate_hz)
    for k in range(n):
        t = 0.01 + k / rate_hz
        ms = int(t * 1000)
        mode = [m for m in flight.modes if m[0] <= t][-1]
        if k % int(rate_hz) == 0 or any(abs(t - m[0]) < 0.5 / rate_hz for m in flight.modes):
            base = apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mode[2] | (apm.MAV_MODE_FLAG_SAFETY_ARMED if mode[3] else 0)
            put(t, apm.MAVLink_heartbeat_message(flight.mav_type, apm.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                 mode[1], apm.MAV_STATE_ACTIVE, 3))
        theta_c, theta = plane_pitch(t)
        theta += math.radians(HOVER_PITCH_OFF_DEG) * (mode[1] in flight.off_modes)
        u = -2.0 * (theta - theta_c)
        pwm = int(round(1500 - 400 * max(-1.0, min(1.0, u / 0.446))))
        put(t, apm.MAVLink_attitude_message(ms, 0.0, theta, 0.0, 0.0, 0.0, 0.0))
        put(t, apm.MAVLink_nav_controller_output_message(0.0, math.degrees(theta_c), 0, 0, 0, 0.0, 0.0, 0.0))
        put(t, apm.MAVLink_scaled_pressure_message(ms, *flight.press_hpa, 1500, 0))
        put(t, apm.MAVLink_vfr_hud_message(25.0, 25.0, 0, 50, 100.0, 0.0))
        put(t, apm.MAVLink_servo_output_raw_message(ms * 1000, 0, 1500, pwm, 1500, 1500, 1500, 1500, 1500, 1500))
    path.write_bytes(bytes(out))


RADIO = (ord("3"), ord("D"))
"""A SiK telemetry radio's (sysid, compid), 51/68: its RADIO_STATUS is no vehicle's traffic, and
pymavlink leaves it out of the loss count."""
LOSSY_CYCLES = 100


def build_lossy(path: Path, n_cycles: int = LOSSY_CYCLES) -> ArduPilotLog:
    """A link that really loses packets, as a ground station logs it: ``n_cycles`` rounds of the
    vehicle's messages (a HEARTBEAT then 17 others, autopilot 1/1), a gimbal's MOUNT_STATUS (1/154),
    a ground station's HEARTBEAT every fifth round (255/190) and a radio's RADIO_STATUS (51/68),
    each stream numbered by its sender; a lost packet used its sequence number and is not in the file.

    The autopilot's losses fall on the last packet before a HEARTBEAT, in 7 rounds of 8 (a radio
    that loses the tail of each second's burst): a monitor that charged each gap to the message after
    it had HEARTBEAT losing 46 % while the link lost under 5 %. The gimbal loses every tenth packet,
    the ground station one packet; the radio's sequence jumps by 3 (it is not counted)."""
    log = ArduPilotLog(path)
    sources = ((1, 1), (1, 154), (255, 190), RADIO)
    mavs = {src: apm.MAVLink(None, srcSystem=src[0], srcComponent=src[1]) for src in sources}
    out = bytearray()
    t_s = T0_S

    def send(src: tuple[int, int], name: str, k: int, lost: bool = False, seq_step: int = 1) -> None:
        nonlocal t_s
        mav = mavs[src]
        packet = bytes(_message(name, k, src[0]).pack(mav))
        mav.seq = (mav.seq + seq_step) % 256
        if lost:
            log.dropped[src] = log.dropped.get(src, 0) + 1
            return
        t_s += 0.002
        out.extend(struct.pack(">Q", int(t_s * 1e6)) + packet)
        log.packets.setdefault(src, []).append(packet)
        log.counts[name] = log.counts.get(name, 0) + 1

    names = ("HEARTBEAT", *COMMON, *ARDUPILOT_ONLY)
    for k in range(n_cycles):
        for i, name in enumerate(names):
            send((1, 1), name, k, lost=i == len(names) - 1 and k % 8 != 0 and k < n_cycles - 1)
        send((1, 154), "MOUNT_STATUS", k, lost=k % 10 == 4)
        if k % 5 == 0:
            send((255, 190), "HEARTBEAT", k, lost=k == 50)
        send(RADIO, "RADIO_STATUS", k, seq_step=3)
    path.write_bytes(bytes(out))
    return log


def write_flights(folder: Path) -> dict[str, Path]:
    """The three kinds of flight as tlogs in ``folder``: "plane", "quadplane" (75 s) and "sub" (60 s)."""
    paths = {name: folder / f"{name}.tlog" for name in ("plane", "quadplane", "sub")}
    build_flight(paths["plane"])
    build_flight(paths["quadplane"], 75.0, flight=QUADPLANE)
    build_flight(paths["sub"], 60.0, flight=SUB)
    return paths
